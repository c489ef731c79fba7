"""Generic Sensor Format (GSF 2.x / 3.x) swath bathymetry.

The record stream is walked here, one record at a time: each record is a big-endian u32 payload
size, a u32 data-identifier word (bit 31: a 4-byte checksum precedes the payload; bits 0-21:
record type), then the payload. The first record of a GSF file is ``GSF_RECORD_HEADER`` whose
payload starts with the version string ``GSF-vMM.mm``; that is what :meth:`GSFReader.sniff`
checks. Swath-bathymetry ping payloads are decoded by ``gsfu`` (pure Python; it handles the
scale factors carried from ping to ping and the per-beam subrecords). gsfu's public
``gsf.iter_records`` cannot be used here: it first indexes the whole file and refuses a
truncated one, so this module streams the framing itself and calls gsfu's ping decoder,
``GSFU.gsfu._decode_swath_bathymetry_ping``, a private function: it is looked up before the
first decode, and a RuntimeError names the installed gsfu version if it ever moves.

Per ping, GSF gives the position of the vessel reference point (WGS 84 lon/lat), the true
heading, and per beam the depth (m, positive down, relative to the sea surface: draft, heave
and any tide the processor applied are included), the across-track offset (m, positive to
starboard) and the along-track offset (m, positive forward), already corrected for attitude.
Beams are placed at ``position + R(grid heading) (along, across)`` in the UTM zone of the
file's first position (or the ``epsg`` the reader is given) and ``z = -depth``. A beam is NaN
when its ``BeamFlags`` byte is non-zero, its depth is the GSF null depth (0), the ping's
``GSF_IGNORE_PING`` flag is set, or the ping has no valid position/heading.
The per-ping nav holds the ping position (grid x, y), roll, pitch and heading of the GSF
ping, and z = minus the transducer depth where a Kongsberg EM subrecord records it (else NaN).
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
from .georef import check_projected_epsg, offsets_to_grid, utm_epsg

try:  # gsfu's module is called GSFU (the distribution is "gsfu")
    from GSFU import gsfu as _gsfu
except ImportError:  # pragma: no cover - gsfu is a declared dependency
    _gsfu = None

__all__ = ["GSFReader"]

#: File scans kept per reader (a few numbers per file).
_SCAN_CACHE = 256

_FRAME = struct.Struct(">II")
_REC_HEADER = 1
_REC_PING = 2
_NUM_REC_TYPES = 13
_MAX_RECORD = 524288  # gsf.h GSF_MAX_RECORD_SIZE
_PING_FIXED = struct.Struct(">IIiiHH")  # sec, nsec, lon*1e7, lat*1e7, beams, centre beam
_NULL_LON, _NULL_LAT, _NULL_HEADING = 181.0, 91.0, 361.0
_NULL_ATTITUDE = 99.0
_IGNORE_PING = 0x0001


def _decoder():
    fn = getattr(_gsfu, "_decode_swath_bathymetry_ping", None) if _gsfu else None
    if fn is None:
        import importlib.metadata as md

        try:
            version = md.version("gsfu")
        except md.PackageNotFoundError:
            version = "not installed"
        raise RuntimeError(
            f"gsfu {version} has no _decode_swath_bathymetry_ping; the GSF reader was "
            "written against gsfu 0.5.1"
        )
    return fn


def _subrecord_name(sensor_id: int | None) -> str | None:
    names = getattr(_gsfu, "_SENSOR_SPECIFIC_SUBRECORD_NAMES", {}) if _gsfu else {}
    return names.get(sensor_id) if sensor_id is not None else None


def _sonar_name(sensor_id: int | None, model: int | None) -> str:
    """Sonar name from the ping's sensor-specific subrecord (and its model number)."""
    name = _subrecord_name(sensor_id)
    if not name:
        return "unknown"
    base = name.replace("_SPECIFIC", "").replace("_RAW", "")
    if base.startswith("EM"):
        # Converters (e.g. CARIS HIPStoGSF) write an EM3-family subrecord with model 0 for
        # other EM sonars, so the subrecord name alone does not name the sonar.
        return f"Kongsberg EM{model}" if model else f"Kongsberg EM (model not recorded; {name})"
    if base.startswith("R2SONIC_"):
        return "R2Sonic " + base.split("_", 1)[1]
    if base.startswith("RESON_"):
        return "Reson " + base.split("_", 1)[1]
    return base.replace("_", " ")


def _major_version(version: str | None) -> int:
    """3 for ``GSF-v03.07``; 3 when the version string cannot be parsed."""
    try:
        return int(version.split("-v", 1)[1].split(".", 1)[0]) if version else 3
    except (IndexError, ValueError):
        return 3


def _sensor_of(payload: bytes, major: int) -> tuple[int | None, int | None]:
    """(sensor-specific subrecord id, model number) of a ping payload; Nones if undecodable."""
    try:
        rec = _decoder()(payload, major, {})
    except (struct.error, IndexError, ValueError):
        return None, None
    model = rec.get("SensorSpecific", {}).get("ModelNumber")
    return rec.get("SensorSpecificID"), (int(model) if model else None)


@dataclass
class _Scan:
    """What a framing walk learnt about a file (cached per file state)."""

    version: str
    major: int
    n_pings: int
    max_beams: int
    first_lon: float | None
    first_lat: float | None
    sensor_id: int | None = None
    model: int | None = None
    record_counts: dict = field(default_factory=dict)


class GSFReader(Reader):
    """Reader of GSF swath-bathymetry files (see the module docstring).

    Args:
        epsg: projected CRS to place the soundings in; default None = the WGS 84 UTM zone of
            the file's first valid ping position.
    """

    name = "gsf"
    suffixes = (".gsf", ".gsf.mb121")

    def __init__(self, epsg: int | None = None):
        self.epsg = check_projected_epsg(epsg) if epsg is not None else None
        self._scans: dict = {}

    # -- framing --------------------------------------------------------------------------

    def sniff(self, path: Path) -> bool:
        try:
            with open(path, "rb") as f:
                head = f.read(32)
        except OSError:
            return False
        return self._header_version(head) is not None

    @staticmethod
    def _header_version(head: bytes) -> str | None:
        if len(head) < 8 + 12:
            return None
        size, word = _FRAME.unpack_from(head, 0)
        if word & 0x003FFFFF != _REC_HEADER or not 12 <= size <= 64:
            return None
        start = 12 if word & 0x80000000 else 8
        text = head[start : start + 12].split(b"\x00", 1)[0]
        if not text.startswith(b"GSF-v"):
            return None
        return text.decode("ascii", "replace")

    def _records(self, path: Path, *, want_payload, warn: bool) -> Iterator[tuple]:
        """Yield ``(offset, record_id, payload_or_prefix)`` for each complete record.

        ``want_payload(record_id)`` returns how many payload bytes to read (-1 = all, 0 =
        skip). A record cut by the end of the file ends the walk (with a warning if ``warn``);
        a framing that cannot be GSF (bad type or size) raises ReaderError.
        """
        size = self._check_file(path)
        with open(path, "rb") as f:
            if self._header_version(f.read(32)) is None:
                raise ReaderError(path, "not a GSF file (no GSF-v header record at byte 0)")
            f.seek(0)
            pos = 0
            while pos < size:
                head = f.read(8)
                if len(head) < 8:
                    self._truncated(path, pos, size - pos, "record header", warn)
                    return
                n, word = _FRAME.unpack(head)
                rid = word & 0x003FFFFF
                extra = 4 if word & 0x80000000 else 0
                if not 1 <= rid < _NUM_REC_TYPES or n > _MAX_RECORD:
                    raise ReaderError(
                        path,
                        f"corrupt GSF record at byte {pos} (type {rid}, {n} bytes): "
                        "not a GSF record boundary",
                    )
                total = 8 + extra + n
                if pos + total > size:
                    self._truncated(path, pos, size - pos, f"record (type {rid})", warn)
                    return
                if extra:
                    f.seek(extra, os.SEEK_CUR)
                want = want_payload(rid)
                if want == 0:
                    f.seek(n, os.SEEK_CUR)
                    payload = b""
                elif want < 0 or want >= n:
                    payload = f.read(n)
                else:
                    payload = f.read(want)
                    f.seek(n - want, os.SEEK_CUR)
                yield pos, rid, payload
                pos += total

    @staticmethod
    def _truncated(path: Path, offset: int, dropped: int, what: str, warn: bool) -> None:
        if warn:
            warnings.warn(
                f"{path}: truncated GSF file: the {what} at byte {offset} is incomplete; "
                f"dropped the last {dropped} bytes (one partial record)",
                stacklevel=4,
            )

    def _scan(self, path: Path) -> _Scan:
        path = Path(path)
        key = self._scan_key(path)
        if key in self._scans:
            return self._scans[key]
        version = None
        n_pings = 0
        max_beams = 0
        first = (None, None)
        sensor = (None, None)
        counts: dict[int, int] = {}

        def want(rid):
            if rid == _REC_HEADER or (rid == _REC_PING and n_pings == 0):
                return -1  # the header, and the first ping in full (for the sonar's name)
            return _PING_FIXED.size if rid == _REC_PING else 0

        for pos, rid, payload in self._records(path, want_payload=want, warn=False):
            counts[rid] = counts.get(rid, 0) + 1
            if rid == _REC_HEADER and version is None:
                version = payload[:12].split(b"\x00", 1)[0].decode("ascii", "replace")
            elif rid == _REC_PING:
                if len(payload) < _PING_FIXED.size:
                    raise ReaderError(path, f"GSF ping record at byte {pos} is too short")
                _s, _ns, lon_raw, lat_raw, nb, _c = _PING_FIXED.unpack_from(payload)
                max_beams = max(max_beams, nb)
                lon, lat = lon_raw / 1e7, lat_raw / 1e7
                if first[0] is None and abs(lon) <= 180 and abs(lat) <= 90 and (lon or lat):
                    first = (lon, lat)
                if n_pings == 0:
                    sensor = _sensor_of(payload, _major_version(version))
                n_pings += 1
        major = _major_version(version)
        scan = _Scan(
            version=version or "unknown",
            major=major,
            n_pings=n_pings,
            max_beams=max_beams,
            first_lon=first[0],
            first_lat=first[1],
            sensor_id=sensor[0],
            model=sensor[1],
            record_counts=counts,
        )
        self._scans[key] = scan
        while len(self._scans) > _SCAN_CACHE:  # oldest first
            self._scans.pop(next(iter(self._scans)))
        return scan

    # -- Reader API -----------------------------------------------------------------------

    def _epsg_for(self, path: Path, scan: _Scan) -> int:
        if self.epsg is not None:
            return self.epsg
        if scan.first_lon is None:
            raise ReaderError(path, "no ping with a valid position: cannot choose a UTM zone")
        return utm_epsg(scan.first_lon, scan.first_lat)

    def info(self, path: Path) -> FileInfo:
        path = Path(path)
        scan = self._scan(path)
        if scan.n_pings == 0:
            raise ReaderError(path, "GSF file holds no swath bathymetry pings")
        names = {int(t): t.name for t in _gsfu.RecordType} if _gsfu else {}
        return FileInfo(
            sonar=_sonar_name(scan.sensor_id, scan.model),
            epsg=self._epsg_for(path, scan),
            n_beams=scan.max_beams,
            extra={
                "format": "GSF",
                "gsf_version": scan.version,
                "pings": scan.n_pings,
                "sensor_subrecord": _subrecord_name(scan.sensor_id),
                "records": {names.get(k, str(k)): v for k, v in sorted(scan.record_counts.items())},
            },
        )

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        path = Path(path)
        self._check_chunk(chunk_pings)
        scan = self._scan(path)
        if scan.n_pings == 0:
            raise ReaderError(path, "GSF file holds no swath bathymetry pings")
        epsg = self._epsg_for(path, scan)
        n_beams = scan.max_beams
        decode = _decoder()
        scale_factors: dict = {}
        rows: list[tuple] = []
        k = 0
        for pos, rid, payload in self._records(
            path, want_payload=lambda r: -1 if r == _REC_PING else 0, warn=True
        ):
            if rid != _REC_PING:
                continue
            try:
                rec = decode(payload, scan.major, scale_factors)
            except (struct.error, IndexError, ValueError) as e:
                raise ReaderError(path, f"cannot decode GSF ping {k} at byte {pos}: {e}") from e
            sec, nsec = struct.unpack_from(">II", payload, 0)
            rows.append(self._ping_row(rec, sec + nsec * 1e-9, n_beams))
            k += 1
            if len(rows) == chunk_pings:
                yield self._block(rows, k - len(rows), epsg)
                rows = []
        if rows:
            yield self._block(rows, k - len(rows), epsg)

    @staticmethod
    def _ping_row(rec: dict, t: float, n_beams: int) -> tuple:
        beams = rec["Beams"]
        depth = np.full(n_beams, np.nan)
        across = np.full(n_beams, np.nan)
        along = np.zeros(n_beams)
        d, a, al, flags = (
            beams.get("Depth_m"),
            beams.get("AcrossTrack_m"),
            beams.get("AlongTrack_m"),
            beams.get("BeamFlags"),
        )
        nb = min(int(rec["NumberBeams"]), n_beams)
        if d is not None and a is not None and len(d) >= nb and len(a) >= nb and nb:
            ok = d[:nb] != 0.0
            if flags is not None and len(flags) >= nb:
                ok &= flags[:nb] == 0
            if rec["PingFlags"] & _IGNORE_PING:
                ok[:] = False
            depth[:nb] = np.where(ok, d[:nb], np.nan)
            across[:nb] = np.where(ok, a[:nb], np.nan)
            if al is not None and len(al) >= nb:
                along[:nb] = al[:nb]
        lon, lat = rec["Longitude_deg"], rec["Latitude_deg"]
        if lon == _NULL_LON or lat == _NULL_LAT or abs(lon) > 180 or abs(lat) > 90:
            lon = lat = np.nan
        heading = rec["Heading_deg"]
        heading = np.nan if heading == _NULL_HEADING else heading

        def att(v):
            return np.nan if v == _NULL_ATTITUDE else v

        tx = rec.get("SensorSpecific", {}).get("TransducerDepth_m")
        tx_z = -float(tx) if tx else np.nan
        return (
            t,
            lon,
            lat,
            heading,
            att(rec["Roll_deg"]),
            att(rec["Pitch_deg"]),
            tx_z,
            depth,
            across,
            along,
        )

    @staticmethod
    def _block(rows: list[tuple], first: int, epsg: int) -> PingBlock:
        t, lon, lat, heading, roll, pitch, tx_z = (
            np.array([r[i] for r in rows], dtype=np.float64) for i in range(7)
        )
        depth = np.stack([r[7] for r in rows])
        across = np.stack([r[8] for r in rows])
        along = np.stack([r[9] for r in rows])
        x, y, x0, y0 = offsets_to_grid(lon, lat, heading, along, across, epsg)
        z = -depth
        bad = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z))
        xyz = np.stack([x, y, z], axis=-1)
        xyz[bad] = np.nan
        nav = np.stack([x0, y0, tx_z, roll, pitch, heading], axis=1)
        n = len(rows)
        return PingBlock(
            xyz=xyz, time=t, nav=nav, ping_in_file=np.arange(first, first + n, dtype=np.int64)
        )
