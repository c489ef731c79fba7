"""Kongsberg ``.kmall`` files: MRZ soundings placed with each ping's own position and heading.

Framing (KMALL Rev F-J): a file is a sequence of datagrams, each a 20-byte header -- u32
length of the whole datagram (bytes, including this field), ``#`` + 3-letter type, u8
datagram version, u8 system id, u16 echo-sounder id (e.g. 2042), u32 seconds and u32
nanoseconds since the UTC epoch -- then the body and the same u32 length again as the last
4 bytes. Every part of a datagram states its own size (``numBytes...`` fields), so parts are
located by those sizes, never by a struct size: newer revisions append fields at the ends of
parts, which is why one parser reads MRZ versions 0-3 (the shared Rev F / v0, Rev H / v2 and
Rev J / v3 files).

Datagrams read (field offsets in bytes from the start of their part):

* ``#MRZ`` (versions 0-3; a higher version is a :class:`ReaderError`), one or more per ping:
  at 20 the partition (u16 parts, u16 part number: a datagram split into parts is joined
  before decoding), at 24 the common part (u16 size, u16 ping counter, u8 rx fans per ping,
  u8 rx fan index, u8 swaths per ping, u8 swath along position, u8 tx / rx transducer
  index, ...), then ping info (u16 size; at 92 u16 tx sectors, u16 bytes per sector, f32
  vessel heading deg, f32 sound speed m/s, f32 tx transducer depth m below the water line,
  f32 ``z_waterLevelReRefPoint`` m; at 124 f64 latitude and f64 longitude deg of the
  vessel reference point at ping time), the tx sectors, rx info (u16 size, u16 main
  soundings, u16 valid main soundings, u16 bytes per sounding; at 26 u16 extra detections,
  u16 extra-detection classes, u16 bytes per class), the extra-detection classes and the
  soundings (at 3 u8 detection type, 2 = rejected; at 4 u8 detection method, 0 = no valid
  detection; at 88 f32 delta latitude and f32 delta longitude deg from the ping position;
  f32 z, y, x in metres from the reference point: z down, y starboard, x forward along the
  heading, levelled).
* ``#SPO`` / ``#CPO`` positions (corrected latitude / longitude f64 at 12 / 20 of the data
  block): used only for pings whose own position is unavailable (SPO preferred; inside the
  SPO span, interpolation gives the ping's own position to < 1 mm on the shared files).
* ``#SKM`` attitude: KM binary samples (at 8 u32 s, u32 ns; at 40 f32 roll, pitch, heading
  deg) for the per-ping roll / pitch columns.
* ``#IIP`` installation parameters: the text (``KEY:a=1;b=2,`` items) is parsed into
  ``FileInfo.extra["installation"]`` (sensor offsets, serial numbers, KMALL revision).

Soundings: ``ping position + R(grid heading) (x, y)`` with the ping's own latitude /
longitude and heading; elevation ``z = z_waterLevelReRefPoint - z_reRefPoint`` (metres,
up, re the water level at ping time; the water level lies ``z_waterLevelReRefPoint`` below
the reference point, so the tx depth below water = installation Z of the tx array minus
it, as the shared files show). Soundings with detection type 2 or method 0 are NaN; extra
detections (water-column targets) are not read. Against the sonar's own per-sounding
latitude / longitude (ping position + delta latitude / longitude) the grid positions agree
to better than 1 mm on every shared file (measured maximum 0.36 mm, on the 90 m wide Rev H
swath; ``tests/test_io_kmall.py`` checks 1 mm).

Pings and beam order: the MRZ datagrams with one ping counter (several receiver fans /
heads, several swaths of a dual-swath ping) form one ping, its beams ordered by swath along
position, then rx fan index, then sounding index (the datagrams' soundings concatenated,
NaN-padded at the end to the file's widest ping); each datagram is georeferenced with its
own position and heading. MRZ version 1 has no shared sample and is read as versions 0 / 2.
Pings are in order of their time (the shared Rev J files log a few pings out of counter
order); ``ping_in_file`` indexes that order. The per-ping nav holds
the ping position (of its first datagram), z = minus the tx transducer depth, roll and pitch
interpolated from SKM and the MRZ vessel heading.

Why our own parser (measured 2026-12-16 on the shared files, python 3.11, numpy 2.4, in a
separate venv):

* ``themachinethatgoesping`` 0.37.1 is not on the package index (newest: 0.35.1, MPL-2.0).
  0.35.1 installs with numpy 2 but pulls in PySide6, pyarrow, numba, rasterio, matplotlib
  (1.8 GB venv); it reads the Rev J files, but refuses both single-MRZ fixtures (Rev F v0,
  Rev H v2: "No transducer found in sensor configuration", they hold no #IIP) and stops on
  the dual-head ``.all`` ("No XYZDatagram datagram in ping!").
* ``pykmall`` 1.1.1 (BSD-2-Clause, needs only numpy, pandas, scipy, pyproj, which we have)
  installs cleanly and its sounding latitude / longitude / depth agree with ours on all
  five files (< 0.4 mm, 0 mm in depth). It was not adopted: it decodes soundings with a
  fixed 120-byte struct and ignores ``numBytesPerSounding`` (the size a newer revision may
  grow), does not join partitioned MRZ datagrams, gives no grid coordinates, prints to
  stdout, fails on a cut file with ``struct.error`` ("unpack requires a buffer of 120
  bytes") rather than reading up to the cut, and is 19x slower (6.3 ms vs 0.33 ms per
  512-beam ping, georeferencing included, 2000 pings / 166 MB).
"""

from __future__ import annotations

import os
import struct
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .base import FileInfo, PingBlock, Reader, ReaderError
from .georef import (
    check_projected_epsg,
    interp_angle_deg,
    interp_linear,
    offsets_to_grid,
    utm_epsg,
)

__all__ = ["KongsbergKmallReader", "parse_installation"]

_HEADER = struct.Struct("<I4sBBHII")  # length, '#XYZ', version, system id, sounder id, s, ns
_MRZ_CMN = struct.Struct("<HHHHBBBBBBBB")  # parts, part no, size, ping counter, fans, ..
_MRZ_VERSIONS = (0, 1, 2, 3)
_PING_INFO_MIN = 144  # the fields read here end with the position (v0 size)
_SOUNDING_MIN = 108  # ... with x_reRefPoint_m
_MAX_DATAGRAM = 1 << 26
_SCAN_CACHE = 4
_NO_POSITION = 180.0  # |lat| or |lon| above this = unavailable (Kongsberg writes 200)
_SAME_PING_S = 5.0  # datagrams with one ping counter further apart are different pings


def _sounding_dtype(itemsize: int) -> np.dtype:
    return np.dtype(
        {
            "names": ["dtype", "method", "dlat", "dlon", "z", "y", "x"],
            "formats": ["u1", "u1", "<f4", "<f4", "<f4", "<f4", "<f4"],
            "offsets": [3, 4, 88, 92, 96, 100, 104],
            "itemsize": itemsize,
        }
    )


def parse_installation(text: str) -> dict:
    """The ``#IIP`` installation text as a dict.

    Items are separated by commas or new lines; ``KEY:a=1;b=2`` becomes
    ``{"KEY": {"a": "1", "b": "2"}}``, ``KEY:value`` and ``KEY=value`` become strings. The
    version and serial-number sections (``VERSIONS:`` ... ``VERSIONS-END``) are flattened as
    ``"VERSIONS.CPU"`` etc.
    """
    out: dict = {}
    section = ""
    for raw in text.replace("\r", "").replace("\n", ",").split(","):
        item = raw.strip().strip("\x00")
        if not item:
            continue
        if item.endswith("-END"):
            section = ""
            continue
        if item.endswith(":") and "=" not in item:
            section = item[:-1] + "."
            continue
        key, sep, value = item.partition(":")
        if not sep or "=" in key:
            key, sep, value = item.partition("=")
        key = section + key.strip()
        if "=" in value:
            out[key] = dict(kv.partition("=")[::2] for kv in value.split(";") if kv.strip())
        else:
            out[key] = value.strip() if sep else ""
    return out


@dataclass
class _Ping:
    time: float
    counter: int
    parts: list = field(default_factory=list)  # [(sort key, [(offset, length), ...]), ...]
    n_beams: int = 0


@dataclass
class _Scan:
    sounder: int
    pings: list
    max_beams: int
    pos: np.ndarray  # (n, 3): t, lon, lat
    att: np.ndarray  # (n, 3): t, roll, pitch
    installation: dict
    versions: list
    fans: int
    swaths: int
    datagrams: dict


class KongsbergKmallReader(Reader):
    """Reader of Kongsberg ``.kmall`` files (MRZ + SPO/CPO + SKM + IIP; see module doc).

    Args:
        epsg: projected CRS to place the soundings in; default None = the WGS 84 UTM zone of
            the first ping's position.
        max_nav_gap_s: how far (s) SKM attitude (and SPO positions, where a ping has none)
            may be extrapolated beyond the first or last sample; beyond that NaN.
    """

    name = "kmall"
    suffixes = (".kmall",)

    def __init__(self, epsg: int | None = None, max_nav_gap_s: float = 2.0):
        self.epsg = check_projected_epsg(epsg) if epsg is not None else None
        self.max_nav_gap_s = float(max_nav_gap_s)
        self._scans: dict = {}

    # -- framing --------------------------------------------------------------------------

    @staticmethod
    def _looks_like_datagram(buf: bytes) -> bool:
        if len(buf) < _HEADER.size:
            return False
        n, typ, _v, _sys, _id, _s, ns = _HEADER.unpack_from(buf, 0)
        if typ[:1] != b"#" or not typ[1:].isalpha() or not typ[1:].isupper():
            return False
        if not _HEADER.size + 4 <= n <= _MAX_DATAGRAM or ns >= 1_000_000_000:
            return False
        return not (n <= len(buf) and struct.unpack_from("<I", buf, n - 4)[0] != n)

    def sniff(self, path: Path) -> bool:
        try:
            with open(path, "rb") as f:
                head = f.read(1 << 17)
        except OSError:
            return False
        return self._looks_like_datagram(head)

    def _datagrams(self, path: Path, *, want, warn: bool) -> Iterator[tuple]:
        """Yield ``(offset, type, version, datagram bytes)``; ``want(type)`` = read it all
        (True) or only its 20-byte header (False). A partial last datagram ends the file
        (with a warning when ``warn``); a broken length is a ReaderError."""
        size = self._check_file(path)
        with open(path, "rb") as f:
            if not self._looks_like_datagram(f.read(1 << 17)):
                raise ReaderError(path, "not a Kongsberg .kmall file (no '#' datagram at byte 0)")
            f.seek(0)
            pos = 0
            while pos < size:
                head = f.read(_HEADER.size)
                n = struct.unpack_from("<I", head, 0)[0] if len(head) >= 4 else 0
                if len(head) < _HEADER.size or pos + n > size:
                    if len(head) == _HEADER.size and not self._looks_like_datagram(head):
                        raise ReaderError(path, f"corrupt datagram at byte {pos}")
                    if warn:
                        warnings.warn(
                            f"{path}: truncated .kmall file: the datagram at byte {pos} is "
                            f"incomplete; dropped the last {size - pos} bytes "
                            "(one partial datagram)",
                            stacklevel=4,
                        )
                    return
                _n, typ, version, *_ = _HEADER.unpack_from(head, 0)
                if typ[:1] != b"#" or not _HEADER.size + 4 <= n <= _MAX_DATAGRAM:
                    raise ReaderError(
                        path,
                        f"corrupt datagram at byte {pos} (length {n}, type {typ!r}): "
                        "not a datagram boundary",
                    )
                name = typ[1:].decode("ascii", "replace")
                if want(name):
                    d = head + f.read(n - _HEADER.size)
                    if struct.unpack_from("<I", d, n - 4)[0] != n:
                        raise ReaderError(
                            path, f"corrupt datagram '#{name}' at byte {pos}: end length differs"
                        )
                else:
                    f.seek(n - _HEADER.size, os.SEEK_CUR)
                    d = head
                yield pos, name, version, d
                pos += n

    # -- scan: pings, navigation, installation --------------------------------------------

    def _scan(self, path: Path) -> _Scan:
        path = Path(path)
        key = self._scan_key(path)
        if key in self._scans:
            return self._scans[key]
        counts: dict[str, int] = {}
        spo, cpo, att = [], [], []
        installation: dict = {}
        pings: list[_Ping] = []
        open_pings: dict[int, _Ping] = {}
        pending = None  # (first part, [(offset, length), ...]) of a split MRZ datagram
        versions: set[int] = set()
        sounder, fans, swaths = 0, 1, 1
        wanted = {"MRZ", "SPO", "CPO", "SKM", "IIP"}
        for off, name, ver, d in self._datagrams(path, want=wanted.__contains__, warn=False):
            try:
                counts[name] = counts.get(name, 0) + 1
                t = _HEADER.unpack_from(d, 0)
                time = t[5] + t[6] * 1e-9
                if name == "MRZ":
                    if ver not in _MRZ_VERSIONS:
                        raise ReaderError(
                            path,
                            f"MRZ datagram at byte {off} has version {ver}: this reader knows "
                            "versions 0-3 (KMALL Rev F-J)",
                        )
                    versions.add(ver)
                    sounder = sounder or t[4]
                    n_parts, part = struct.unpack_from("<HH", d, 20)
                    if n_parts > 1 and part > 1:  # a continuation: only part 1 has the body
                        if pending and len(pending[1]) == part - 1:
                            pending[1].append((off, len(d)))
                        if not pending or part < n_parts or len(pending[1]) != n_parts:
                            continue
                        d0, chunks = pending
                        pending = None
                    elif n_parts > 1:
                        pending = (d, [(off, len(d))])  # parts follow one another in the file
                        continue
                    else:
                        d0, chunks = d, [(off, len(d))]
                    _np, _p, _sz, cnt, nfans, fan, nsw, swath, *_ = _MRZ_CMN.unpack_from(d0, 20)
                    time = _HEADER.unpack_from(d0, 0)[5] + _HEADER.unpack_from(d0, 0)[6] * 1e-9
                    fans, swaths = max(fans, nfans), max(swaths, nsw)
                    n_beams = self._n_soundings(path, off, self._join(path, chunks, d))
                    ping = open_pings.get(cnt)
                    if ping is None or abs(ping.time - time) > _SAME_PING_S:
                        ping = _Ping(time=time, counter=cnt)
                        open_pings[cnt] = ping
                        pings.append(ping)
                    ping.time = min(ping.time, time)
                    ping.parts.append(((swath, fan, len(ping.parts)), chunks))
                    ping.n_beams += n_beams
                elif name in ("SPO", "CPO"):
                    (ncmn,) = struct.unpack_from("<H", d, 20)
                    if 20 + ncmn + 28 <= len(d) - 4:
                        lat, lon = struct.unpack_from("<dd", d, 20 + ncmn + 12)
                        (spo if name == "SPO" else cpo).append((time, lon, lat))
                elif name == "SKM":
                    nbi, _ss, _st, _fmt, ns, nbs = struct.unpack_from("<HBBHHH", d, 20)
                    for k in range(ns):
                        p = 20 + nbi + k * nbs
                        if p + 52 > len(d) - 4:
                            break
                        s, nsec = struct.unpack_from("<II", d, p + 8)
                        roll, pitch = struct.unpack_from("<ff", d, p + 40)
                        att.append((s + nsec * 1e-9, roll, pitch))
                elif name == "IIP" and not installation:
                    # u16 part size, u16 info, u16 status, then the text
                    text = d[26 : len(d) - 4].split(b"\x00", 1)[0].decode("latin-1")
                    installation = parse_installation(text)
            except struct.error:
                raise ReaderError(path, f"datagram '#{name}' at byte {off} is too short") from None
        pings.sort(key=lambda p: p.time)
        for p in pings:
            p.parts.sort(key=lambda x: x[0])
        pos = np.array(spo or cpo, dtype=np.float64).reshape(-1, 3)
        pos = pos[np.argsort(pos[:, 0], kind="stable")]
        att_a = np.array(att, dtype=np.float64).reshape(-1, 3)
        att_a = att_a[np.argsort(att_a[:, 0], kind="stable")]
        scan = _Scan(
            sounder=sounder,
            pings=pings,
            max_beams=max((p.n_beams for p in pings), default=0),
            pos=pos,
            att=att_a,
            installation=installation,
            versions=sorted(versions),
            fans=fans,
            swaths=swaths,
            datagrams=counts,
        )
        self._scans[key] = scan
        while len(self._scans) > _SCAN_CACHE:
            self._scans.pop(next(iter(self._scans)))
        return scan

    @staticmethod
    def _join(path: Path, chunks: list, last: bytes) -> bytes:
        """The datagram bytes of one MRZ, its parts joined (each part's data after the
        24-byte header + partition and before the closing length)."""
        if len(chunks) == 1:
            return last
        with open(path, "rb") as f:
            out = []
            for i, (off, n) in enumerate(chunks):
                f.seek(off)
                d = f.read(n)
                out.append(d[: n - 4] if i == 0 else d[24 : n - 4])
            return b"".join(out) + b"\0\0\0\0"

    @staticmethod
    def _layout(path: Path, off: int, d: bytes) -> tuple[int, int, int, int]:
        """``(ping info offset, soundings offset, main soundings, bytes per sounding)``."""
        try:
            (ncmn,) = struct.unpack_from("<H", d, 24)
            pi = 24 + ncmn
            (npi,) = struct.unpack_from("<H", d, pi)
            ntx, nbtx = struct.unpack_from("<HH", d, pi + 92)
            rx = pi + npi + ntx * nbtx
            nrx, nmax, _nvalid, nbs = struct.unpack_from("<HHHH", d, rx)
            _ned, nclass, nbclass = struct.unpack_from("<HHH", d, rx + 26)
        except struct.error:
            raise ReaderError(path, f"MRZ datagram at byte {off} is too short") from None
        s0 = rx + nrx + nclass * nbclass
        if npi < _PING_INFO_MIN or nbs < _SOUNDING_MIN or s0 + nmax * nbs > len(d) - 4:
            raise ReaderError(
                path, f"MRZ datagram at byte {off}: part sizes do not fit its length {len(d)}"
            )
        return pi, s0, nmax, nbs

    def _n_soundings(self, path: Path, off: int, d: bytes) -> int:
        return self._layout(path, off, d)[2]

    def _epsg_for(self, path: Path, scan: _Scan, first: tuple | None) -> int:
        if self.epsg is not None:
            return self.epsg
        if first is not None:
            return utm_epsg(first[0], first[1])
        if len(scan.pos):
            return utm_epsg(scan.pos[0, 1], scan.pos[0, 2])
        raise ReaderError(path, "no position in the MRZ or SPO datagrams: cannot place them")

    def _first_position(self, path: Path, scan: _Scan) -> tuple | None:
        for ping in scan.pings[:50]:
            lon, lat = self._decode(path, ping.parts[0][1])["lonlat"]
            if abs(lat) <= 90 and abs(lon) <= _NO_POSITION:
                return lon, lat
        return None

    @staticmethod
    def _no_mrz(scan: _Scan) -> str:
        wc = scan.datagrams.get("MWC", 0)
        hint = (
            f" (it holds {wc} water-column '#MWC' datagrams: a .kmwcd file? "
            "the soundings are in the matching .kmall)"
            if wc
            else ""
        )
        return f".kmall file holds no MRZ soundings{hint}"

    # -- decoding -------------------------------------------------------------------------

    def _decode(self, path: Path, chunks: list, d: bytes | None = None) -> dict:
        if d is None:
            with open(path, "rb") as f:
                f.seek(chunks[-1][0])
                d = f.read(chunks[-1][1])
            d = self._join(path, chunks, d)
        off = chunks[0][0]
        pi, s0, nmax, nbs = self._layout(path, off, d)
        heading, _ss, txd, zwl = struct.unpack_from("<ffff", d, pi + 96)
        lat, lon = struct.unpack_from("<dd", d, pi + 124)
        s = np.frombuffer(d, _sounding_dtype(nbs), nmax, s0)
        return {"heading": heading, "txd": txd, "zwl": zwl, "lonlat": (lon, lat), "s": s}

    # -- Reader API -----------------------------------------------------------------------

    def info(self, path: Path) -> FileInfo:
        path = Path(path)
        scan = self._scan(path)
        if not scan.pings:
            raise ReaderError(path, self._no_mrz(scan))
        inst = scan.installation
        serials = [
            int(v["N"])
            for k, v in inst.items()
            if k.startswith("TRAI_") and isinstance(v, dict) and v.get("N", "").isdigit()
        ]
        return FileInfo(
            sonar=f"Kongsberg EM{scan.sounder}",
            epsg=self._epsg_for(path, scan, self._first_position(path, scan)),
            n_beams=scan.max_beams,
            extra={
                "format": "Kongsberg .kmall",
                "kmall_revision": inst.get("KMALL", "unknown"),
                "mrz_versions": scan.versions,
                "pings": len(scan.pings),
                "rx_fans_per_ping": scan.fans,
                "swaths_per_ping": scan.swaths,
                "heads_serial": serials,
                "pu_serial": inst.get("SN", ""),
                "position_fixes": len(scan.pos),
                "attitude_samples": len(scan.att),
                "installation": inst,
                "datagrams": dict(sorted(scan.datagrams.items())),
            },
        )

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        path = Path(path)
        self._check_chunk(chunk_pings)
        scan = self._scan(path)
        if not scan.pings:
            raise ReaderError(path, self._no_mrz(scan))
        # warn once about a cut file (the scan itself is silent)
        for _ in self._datagrams(path, want=lambda _n: False, warn=True):
            pass
        epsg = self._epsg_for(path, scan, self._first_position(path, scan))
        for first in range(0, len(scan.pings), chunk_pings):
            yield self._block(path, scan, first, scan.pings[first : first + chunk_pings], epsg)

    def _block(self, path: Path, scan: _Scan, first: int, pings: list, epsg: int) -> PingBlock:
        n, m = len(pings), scan.max_beams
        rows = []  # one per MRZ datagram: (ping, beam offset, decoded)
        for i, ping in enumerate(pings):
            b0 = 0
            for _key, chunks in ping.parts:
                dec = self._decode(path, chunks)
                rows.append((i, b0, dec))
                b0 += dec["s"].size
        k = max(r[2]["s"].size for r in rows)
        along = np.full((len(rows), k), np.nan)
        across = np.full((len(rows), k), np.nan)
        elev = np.full((len(rows), k), np.nan)
        lon = np.empty(len(rows))
        lat = np.empty(len(rows))
        heading = np.empty(len(rows))
        t_row = np.array([pings[r[0]].time for r in rows])
        for j, (_i, _b0, dec) in enumerate(rows):
            s = dec["s"]
            ok = (s["dtype"] != 2) & (s["method"] != 0)
            along[j, : s.size] = np.where(ok, s["x"], np.nan)
            across[j, : s.size] = np.where(ok, s["y"], np.nan)
            elev[j, : s.size] = np.where(ok, dec["zwl"] - s["z"].astype(np.float64), np.nan)
            lon[j], lat[j] = dec["lonlat"]
            heading[j] = dec["heading"]
        missing = (np.abs(lat) > 90) | (np.abs(lon) > _NO_POSITION) | ~np.isfinite(lat + lon)
        if missing.any():  # fall back on the SPO / CPO fixes
            p, gap = scan.pos, self.max_nav_gap_s
            lon[missing] = interp_angle_deg(t_row[missing], p[:, 0], p[:, 1], max_extrapolate_s=gap)
            lon = (lon + 180.0) % 360.0 - 180.0
            lat[missing] = interp_linear(t_row[missing], p[:, 0], p[:, 2], max_extrapolate_s=gap)
        x, y, x0, y0 = offsets_to_grid(lon, lat, heading, along, across, epsg)
        xyz = np.full((n, m, 3), np.nan)
        nav = np.full((n, 6), np.nan)
        seen = np.zeros(n, dtype=bool)
        for j, (i, b0, dec) in enumerate(rows):
            ns = dec["s"].size
            xyz[i, b0 : b0 + ns] = np.stack([x[j, :ns], y[j, :ns], elev[j, :ns]], axis=-1)
            if not seen[i]:
                nav[i, [0, 1, 2, 5]] = x0[j], y0[j], -dec["txd"], heading[j]
                seen[i] = True
        xyz[~np.isfinite(xyz).all(axis=-1)] = np.nan
        t = np.array([p.time for p in pings])
        a, gap = scan.att, self.max_nav_gap_s
        nav[:, 3] = interp_linear(t, a[:, 0], a[:, 1], max_extrapolate_s=gap)
        nav[:, 4] = interp_linear(t, a[:, 0], a[:, 2], max_extrapolate_s=gap)
        return PingBlock(
            xyz=xyz, time=t, nav=nav, ping_in_file=np.arange(first, first + n, dtype=np.int64)
        )
