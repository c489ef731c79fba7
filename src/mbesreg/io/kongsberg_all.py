"""Kongsberg EM-series ``.all`` files: XYZ88 soundings placed with the position datagrams.

A ``.all`` file is a sequence of datagrams, each a little-endian u32 length (bytes that
follow it) and then: STX ``0x02``, u8 type, u16 EM model, u32 date ``YYYYMMDD``, u32 time
(ms since midnight UTC), u16 counter, u16 serial number, the body, ``ETX 0x03`` and a u16
checksum (the byte sum from the type byte to the byte before ETX). The datagrams read here
(layouts checked against the shared EM710 file, whose checksums all verify):

* ``X`` (0x58) XYZ88, one per ping: after the 16-byte common header, u16 heading (0.01 deg,
  true), u16 sound speed at the transducer (0.1 m/s), f32 transmit-transducer depth (m,
  re the water level at ping time), u16 beams N, u16 valid detections, f32 sampling
  frequency, u8 scanning info, 3 spare -> beams start 36 bytes into the datagram, 20
  bytes each: f32 depth z (m, down, from the transmit transducer), f32 across-track y
  (m, starboard), f32 along-track x (m, forward), u16 detection window, u8 quality
  factor, i8 incidence-angle adjustment, u8 detection info (bit 7 = invalid), i8
  real-time cleaning info, i16 reflectivity. x and y are relative to the positioning
  system's reference point and already corrected for attitude.
* ``P`` (0x50) position: i32 latitude (deg * 2e7, i.e. ``raw / 2e7``: the shared file gives
  -32.1537 deg, which matches the GGA string embedded in the same datagram; ``raw * 2e-7``
  would be -128 deg), i32 longitude (deg * 1e7), u16 fix quality, u16 speed, u16 course,
  u16 heading, u8 position-system descriptor (bit 7 set = the active system; only those
  fixes are used when any is active), then the raw input string.
* ``A`` (0x41) attitude (only for the per-ping roll/pitch columns): u16 N, then N x (u16 ms
  since the datagram time, u16 status, i16 roll, i16 pitch 0.01 deg, i16 heave cm, u16
  heading 0.01 deg), then u8 sensor descriptor. With several motion sensors, the one whose
  heading agrees best with the XYZ88 headings is used.

Soundings: ``position(ping time) + R(grid heading) (along, across)`` with the position
linearly interpolated from the fixes of the active system, the heading of the XYZ88
datagram; ``z = -(depth + transducer depth)`` (elevation re the water level at ping time).
Beams with detection-info bit 7 set are NaN. The per-ping nav holds the interpolated position,
z = minus the transducer depth, roll and pitch from the motion sensor and the XYZ88 heading.
Pings and heads: the XYZ88 datagrams with one ping counter (a dual-head EM2040 writes one
per head, the two heads' datagrams interleaved in the file) form one ping, in order of first
appearance. Its beams are the heads' blocks in ascending serial number (``FileInfo.extra
["heads_serial"]``), each block ``max beams per head`` wide (NaN-padded; a head missing from
a ping leaves its block NaN), so ``n_beams = heads x max beams per head``. Each head's
soundings are placed with its own datagram's time, heading and transducer depth (both heads'
offsets are from the same reference point); the ping time and nav are those of the lowest
serial present.
"""

from __future__ import annotations

import calendar
import os
import struct
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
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

__all__ = ["KongsbergAllReader"]

#: File scans kept per reader (they hold the position and attitude series).
_SCAN_CACHE = 4

_LEN = struct.Struct("<I")
_COMMON = struct.Struct("<BBHIIHH")  # stx, type, model, date, ms, counter, serial (16 bytes)
_XYZ88 = struct.Struct("<HHfHHfB3x")  # after the common header; ends 36 bytes in
_POS = struct.Struct("<iiHHHHBB")
_BEAM = np.dtype(
    [
        ("depth", "<f4"),
        ("across", "<f4"),
        ("along", "<f4"),
        ("window", "<u2"),
        ("quality", "u1"),
        ("incidence", "i1"),
        ("detection", "u1"),
        ("cleaning", "i1"),
        ("reflectivity", "<i2"),
    ]
)
_ATT = np.dtype(
    [
        ("ms", "<u2"),
        ("status", "<u2"),
        ("roll", "<i2"),
        ("pitch", "<i2"),
        ("heave", "<i2"),
        ("heading", "<u2"),
    ]
)
_STX, _ETX = 0x02, 0x03
_T_XYZ, _T_POS, _T_ATT = 0x58, 0x50, 0x41
_BEAMS_AT = 36
_MAX_DATAGRAM = 1 << 24
_INVALID = 0x80
_SAME_PING_S = 5.0  # XYZ88 datagrams with one ping counter further apart: different pings


def _epoch(cache: dict, date: int, ms: int) -> float:
    if date not in cache:
        y, m, d = date // 10000, date // 100 % 100, date % 100
        try:
            cache[date] = float(calendar.timegm((y, m, d, 0, 0, 0)))
        except (ValueError, OverflowError):
            cache[date] = np.nan
    return cache[date] + ms * 1e-3


def _no_xyz88(scan: _Scan) -> str:
    older = scan.datagrams.get("D", 0)
    hint = f" ({older} older depth 'D' datagrams: not supported)" if older else ""
    return f".all file holds no XYZ88 ('X') datagrams{hint}"


def _checksum_ok(d: bytes) -> bool:
    (stored,) = struct.unpack_from("<H", d, len(d) - 2)
    return int(np.frombuffer(d, np.uint8, len(d) - 4, 1).sum()) & 0xFFFF == stored


@dataclass
class _Scan:
    model: int
    n_pings: int
    max_beams: int  # per head
    heads: list  # serial numbers, ascending
    xyz: list  # per XYZ88 datagram: (offset, ping index, head index)
    pos: np.ndarray  # (n, 3): t, lon, lat (active system)
    att: np.ndarray  # (n, 4): t, roll, pitch, heading (chosen sensor)
    datagrams: dict


class KongsbergAllReader(Reader):
    """Reader of Kongsberg ``.all`` files (XYZ88 + position datagrams; see module doc).

    Args:
        epsg: projected CRS to place the soundings in; default None = the WGS 84 UTM zone of
            the first position fix.
        max_nav_gap_s: how far (s) positions may be extrapolated beyond the first or last
            fix; pings further out get NaN soundings.
        verify_checksums: check each XYZ88 / position datagram's checksum (a mismatch is a
            ReaderError naming the byte offset).
    """

    name = "all"
    suffixes = (".all",)

    def __init__(
        self, epsg: int | None = None, max_nav_gap_s: float = 2.0, verify_checksums: bool = True
    ):
        self.epsg = check_projected_epsg(epsg) if epsg is not None else None
        self.max_nav_gap_s = float(max_nav_gap_s)
        self.verify_checksums = bool(verify_checksums)
        self._scans: dict = {}

    # -- framing --------------------------------------------------------------------------

    @staticmethod
    def _looks_like_datagram(buf: bytes) -> bool:
        if len(buf) < 4 + _COMMON.size:
            return False
        (n,) = _LEN.unpack_from(buf, 0)
        stx, typ, model, date, ms, _c, _s = _COMMON.unpack_from(buf, 4)
        if stx != _STX or not 0x30 <= typ <= 0x7A or not 16 <= n <= _MAX_DATAGRAM:
            return False
        if not (19_700_101 <= date <= 29_991_231 or date == 0) or ms >= 86_400_000:
            return False
        if not 100 <= model <= 9999:
            return False
        return not (4 + n <= len(buf) and buf[4 + n - 3] != _ETX)

    def sniff(self, path: Path) -> bool:
        try:
            with open(path, "rb") as f:
                head = f.read(4096)
        except OSError:
            return False
        return self._looks_like_datagram(head)

    def _datagrams(self, path: Path, *, want, warn: bool) -> Iterator[tuple]:
        """Yield ``(offset, type, datagram)`` (bytes from STX to the checksum) per datagram.

        ``want(type)`` says how many bytes of the datagram to read: -1 = all (the ETX and the
        checksum are then verified), k = the first k bytes, 0 = only the 16-byte common
        header.
        """
        size = self._check_file(path)
        with open(path, "rb") as f:
            if not self._looks_like_datagram(f.read(4096)):
                raise ReaderError(path, "not a Kongsberg .all file (no STX datagram at byte 0)")
            f.seek(0)
            pos = 0
            while pos < size:
                head = f.read(4 + _COMMON.size)
                if len(head) < 4 + _COMMON.size:
                    self._truncated(path, pos, size - pos, "datagram header", warn)
                    return
                (n,) = _LEN.unpack_from(head, 0)
                stx, typ = head[4], head[5]
                if stx != _STX or not 16 <= n <= _MAX_DATAGRAM:
                    raise ReaderError(
                        path,
                        f"corrupt datagram at byte {pos} (length {n}, STX {stx:#04x}): "
                        "not a datagram boundary",
                    )
                if pos + 4 + n > size:
                    self._truncated(path, pos, size - pos, f"datagram (type {chr(typ)!r})", warn)
                    return
                k = want(typ)
                if k < 0 or k >= n:
                    d = head[4:] + f.read(n - _COMMON.size)
                    if d[-3] != _ETX:
                        raise ReaderError(path, f"corrupt datagram at byte {pos}: no ETX")
                    if self.verify_checksums and not _checksum_ok(d):
                        raise ReaderError(
                            path, f"checksum mismatch in datagram {chr(typ)!r} at byte {pos}"
                        )
                elif k > _COMMON.size:
                    d = head[4:] + f.read(k - _COMMON.size)
                    f.seek(n - k, os.SEEK_CUR)
                else:
                    f.seek(n - _COMMON.size, os.SEEK_CUR)
                    d = head[4:]
                yield pos, typ, d
                pos += 4 + n

    @staticmethod
    def _truncated(path: Path, offset: int, dropped: int, what: str, warn: bool) -> None:
        if warn:
            warnings.warn(
                f"{path}: truncated .all file: the {what} at byte {offset} is incomplete; "
                f"dropped the last {dropped} bytes (one partial datagram)",
                stacklevel=4,
            )

    def _scan(self, path: Path) -> _Scan:
        path = Path(path)
        key = self._scan_key(path)
        if key in self._scans:
            return self._scans[key]
        days: dict = {}
        pos_rows, att_rows, ping_hd = [], [], []
        n_pings, max_beams, model = 0, 0, 0
        heads: list[int] = []
        xyz_rows: list[tuple] = []  # (offset, ping index, serial)
        open_pings: dict = {}  # ping counter -> (ping index, time)
        counts: dict[str, int] = {}
        for _off, typ, d in self._datagrams(
            path, want=lambda t: -1 if t in (_T_POS, _T_ATT) else _BEAMS_AT, warn=False
        ):
            counts[chr(typ)] = counts.get(chr(typ), 0) + 1
            _stx, _t, mdl, date, ms, _cnt, serial = _COMMON.unpack_from(d, 0)
            if typ == _T_XYZ:
                model = model or mdl
                if len(d) < _BEAMS_AT:
                    raise ReaderError(path, f"XYZ88 datagram at byte {_off} is too short")
                heading, _ss, _txd, nb, _nv, _fs, _scan_info = _XYZ88.unpack_from(d, _COMMON.size)
                max_beams = max(max_beams, nb)
                t_dg = _epoch(days, date, ms)
                ping_hd.append((t_dg, heading * 0.01))
                if serial not in heads:
                    heads.append(serial)
                k = open_pings.get(_cnt)
                if k is None or not abs(k[1] - t_dg) <= _SAME_PING_S:
                    k = open_pings[_cnt] = (n_pings, t_dg)
                    n_pings += 1
                xyz_rows.append((_off, k[0], serial))
            elif typ == _T_POS:
                lat_raw, lon_raw, _q, _spd, _crs, _hd, desc, _n = _POS.unpack_from(d, _COMMON.size)
                pos_rows.append((_epoch(days, date, ms), lon_raw / 1e7, lat_raw / 2e7, desc))
            elif typ == _T_ATT:
                (n,) = struct.unpack_from("<H", d, _COMMON.size)
                if _COMMON.size + 2 + n * _ATT.itemsize + 1 > len(d) - 3:
                    continue
                e = np.frombuffer(d, _ATT, n, _COMMON.size + 2)
                desc = d[_COMMON.size + 2 + n * _ATT.itemsize]
                t0 = _epoch(days, date, ms)
                att_rows.append(
                    np.stack(
                        [
                            t0 + e["ms"] * 1e-3,
                            e["roll"] * 0.01,
                            e["pitch"] * 0.01,
                            e["heading"] * 0.01,
                            np.full(n, float(desc)),
                        ],
                        axis=1,
                    )
                )
        pos = np.array(pos_rows, dtype=np.float64).reshape(-1, 4)
        if len(pos):
            desc = pos[:, 3].astype(int)
            active = (desc & 0x80) != 0
            if active.any():
                pos = pos[active]
            else:
                vals, cnt = np.unique(desc, return_counts=True)
                pos = pos[desc == vals[np.argmax(cnt)]]
            pos = pos[np.argsort(pos[:, 0], kind="stable")]
        att = np.concatenate(att_rows) if att_rows else np.zeros((0, 5))
        att = self._pick_attitude(att, np.array(ping_hd).reshape(-1, 2))
        scan = _Scan(
            model=model,
            n_pings=n_pings,
            max_beams=max_beams,
            heads=sorted(heads),
            xyz=[(o, k, sorted(heads).index(h)) for o, k, h in xyz_rows],
            pos=pos[:, :3],
            att=att,
            datagrams=counts,
        )
        self._scans[key] = scan
        while len(self._scans) > _SCAN_CACHE:  # oldest first
            self._scans.pop(next(iter(self._scans)))
        return scan

    @staticmethod
    def _pick_attitude(att: np.ndarray, ping_hd: np.ndarray) -> np.ndarray:
        """The attitude samples of the motion sensor whose heading matches XYZ88's best."""
        if len(att) == 0:
            return np.zeros((0, 4))
        best, best_err = None, np.inf
        for desc in np.unique(att[:, 4]):
            a = att[att[:, 4] == desc]
            a = a[np.argsort(a[:, 0], kind="stable")]
            if len(ping_hd):
                h = interp_angle_deg(ping_hd[:, 0], a[:, 0], a[:, 3], max_extrapolate_s=5.0)
                diff = np.abs((h - ping_hd[:, 1] + 180.0) % 360.0 - 180.0)
                err = float(np.nanmedian(diff)) if np.isfinite(diff).any() else np.inf
            else:
                err = 0.0
            if best is None or err < best_err:
                best, best_err = a, err
        return best[:, :4]

    def _epsg_for(self, path: Path, scan: _Scan) -> int:
        if self.epsg is not None:
            return self.epsg
        if len(scan.pos) == 0:
            raise ReaderError(path, "no position datagrams: cannot place the soundings")
        return utm_epsg(scan.pos[0, 1], scan.pos[0, 2])

    # -- Reader API -----------------------------------------------------------------------

    def info(self, path: Path) -> FileInfo:
        path = Path(path)
        scan = self._scan(path)
        if scan.n_pings == 0:
            raise ReaderError(path, _no_xyz88(scan))
        return FileInfo(
            sonar=f"Kongsberg EM{scan.model}",
            epsg=self._epsg_for(path, scan),
            n_beams=scan.max_beams * len(scan.heads),
            extra={
                "format": "Kongsberg .all",
                "pings": scan.n_pings,
                "heads_serial": [int(h) for h in scan.heads],
                "position_fixes": len(scan.pos),
                "datagrams": dict(sorted(scan.datagrams.items())),
            },
        )

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        path = Path(path)
        self._check_chunk(chunk_pings)
        scan = self._scan(path)
        if scan.n_pings == 0:
            raise ReaderError(path, _no_xyz88(scan))
        epsg = self._epsg_for(path, scan)
        for _ in self._datagrams(path, want=lambda t: 0, warn=True):
            pass  # a pass over the headers, to warn about a cut file
        by_ping: dict[int, list] = {}
        for off, k, head in scan.xyz:
            by_ping.setdefault(k, []).append((head, off))
        with open(path, "rb") as f:
            for first in range(0, scan.n_pings, chunk_pings):
                pings = range(first, min(first + chunk_pings, scan.n_pings))
                rows = [
                    (i, head, *self._xyz88(path, f, off))
                    for i, k in enumerate(pings)
                    for head, off in sorted(by_ping.get(k, []))
                ]
                yield self._block(rows, len(pings), first, scan, epsg)

    def _xyz88(self, path: Path, f, off: int) -> tuple:
        """``(time s, heading deg, transducer depth m, beams)`` of the XYZ88 at ``off``."""
        f.seek(off)
        (n,) = _LEN.unpack(f.read(4))
        d = f.read(n)
        if d[-3] != _ETX:
            raise ReaderError(path, f"corrupt datagram at byte {off}: no ETX")
        if self.verify_checksums and not _checksum_ok(d):
            raise ReaderError(path, f"checksum mismatch in datagram 'X' at byte {off}")
        _stx, _t, _m, date, ms, _cnt, _serial = _COMMON.unpack_from(d, 0)
        heading, _ss, txd, nb, _nv, _fs, _si = _XYZ88.unpack_from(d, _COMMON.size)
        if _BEAMS_AT + nb * _BEAM.itemsize > len(d) - 3:
            raise ReaderError(path, f"XYZ88 datagram at byte {off} too short for {nb} beams")
        beams = np.frombuffer(d, _BEAM, nb, _BEAMS_AT)
        return _epoch({}, date, ms), heading * 0.01, float(txd), beams

    def _block(self, rows: list[tuple], n: int, first: int, scan: _Scan, epsg: int) -> PingBlock:
        """One block from ``rows`` = (ping in block, head index, time, heading, txd, beams)
        per XYZ88 datagram: each georeferenced with its own time and heading."""
        m = scan.max_beams
        depth = np.full((len(rows), m), np.nan)
        across = np.full((len(rows), m), np.nan)
        along = np.full((len(rows), m), np.nan)
        for j, (_i, _h, _t, _hd, txd, b) in enumerate(rows):
            ok = (b["detection"] & _INVALID) == 0
            nb = b.size
            depth[j, :nb] = np.where(ok, b["depth"] + txd, np.nan)
            across[j, :nb] = np.where(ok, b["across"], np.nan)
            along[j, :nb] = np.where(ok, b["along"], np.nan)
        t = np.array([r[2] for r in rows])
        heading = np.array([r[3] for r in rows])
        txd = np.array([r[4] for r in rows])
        gap = self.max_nav_gap_s
        p = scan.pos
        lon = (interp_angle_deg(t, p[:, 0], p[:, 1], max_extrapolate_s=gap) + 180.0) % 360 - 180
        lat = interp_linear(t, p[:, 0], p[:, 2], max_extrapolate_s=gap)
        x, y, x0, y0 = offsets_to_grid(lon, lat, heading, along, across, epsg)
        xyz = np.full((n, m * len(scan.heads), 3), np.nan)
        ping_t = np.full(n, np.nan)
        nav = np.full((n, 6), np.nan)
        for j, (i, h, *_r) in enumerate(rows):
            xyz[i, h * m : (h + 1) * m] = np.stack([x[j], y[j], -depth[j]], axis=-1)
            if np.isnan(ping_t[i]):  # rows are in head order: the lowest serial present
                ping_t[i] = t[j]
                nav[i, [0, 1, 2, 5]] = x0[j], y0[j], -txd[j], heading[j]
        xyz[~np.isfinite(xyz).all(axis=-1)] = np.nan
        a = scan.att
        nav[:, 3] = interp_linear(ping_t, a[:, 0], a[:, 1], max_extrapolate_s=gap)
        nav[:, 4] = interp_linear(ping_t, a[:, 0], a[:, 2], max_extrapolate_s=gap)
        return PingBlock(
            xyz=xyz, time=ping_t, nav=nav, ping_in_file=np.arange(first, first + n, dtype=np.int64)
        )
