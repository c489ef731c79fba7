"""XTF (eXtended Triton Format) files holding R2Sonic ``BTH0`` bathymetry.

Layout (little-endian XTF framing, big-endian R2Sonic payload):

* a 1024-byte file header (``pyxtf.XTFFileHeader``; ``FileFormat`` byte 0 = 123), followed
  by 1024-byte blocks of further channel descriptions when the file has more than 6 channels;
* packets, each starting with the 14-byte packet header: u16 magic ``0xFACE``, u8 header
  type, u8 sub-channel, u16 channels to follow, 2 x u16 reserved, u32 ``NumBytesThisRecord``
  (the whole packet, padding included);
* type 107 (``pyxtf.XTFPosRawNavigation``): raw WGS 84 lon/lat of the vessel reference
  point. Its time is Y/M/D h:m:s plus a u16 that pyxtf calls ``Microsecond`` but that
  counts **tenths of milliseconds** (the XTF spec's ``TenthsOfMilliseconds``; in the shared
  R2Sonic file it steps by 400 every 40 ms);
* type 3 (``pyxtf.XTFAttitudeData``): roll (positive starboard down), pitch (positive bow
  up), heave (m, positive up), heading (degrees true), time Y/M/D h:m:s + milliseconds;
* type 65 (QINSy R2Sonic bathy; 68, the R2Sonic bathy type, has the same layout): a
  256-byte ``pyxtf.XTFPingHeader`` then the R2Sonic ``BTH0`` packet: ``'BTH0'``, u32 size
  (bytes from ``'BTH0'`` on), u32 stream id, then sections, each a 2-char name and a u16
  size (bytes, section header included):

  - ``H0`` (116 bytes): model and serial (12 chars each), u32 time s + u32 time ns (UTC
    epoch), u32 ping number, f32 ping period, **f32 sound speed (m/s)**, frequency, Tx
    power, pulse width, 4 beam-width/steering angles, u16 + i16, 7 x f32 Rx settings,
    u32 reserved, u16 reserved, **u16 points** (beams);
  - ``R0``: f32 scale, u16 range[points]; two-way travel time = range * scale (s);
  - ``A2``: f32 first angle, f32 scale, 6 x f32 reserved, u16 step[points];
    angle[n] = first + (step[0] + ... + step[n]) * scale (rad, relative to the array,
    port negative, increasing to starboard); ``A0`` (equi-angle mode): f32 first,
    f32 last, angles evenly spaced;
  - ``Q0``: 4 quality bits per point, packed into big-endian u32 words, first point in
    the most significant nibble; bit 3 = phase detection, bit 2 = magnitude detection.

Why the packets are walked here rather than by ``pyxtf.xtf_read_gen``: that generator loads a
pickled ``.pyxtf_idx`` file from beside the input if one exists (untrusted code, and a stale
index silently misreads), it warns once per type-65 packet ("no implementation"), it refuses
files with more than 6 channels and a truncated file ends it with a bare RuntimeError. The
packet bodies are still decoded with pyxtf's ctypes structures.

Georeferencing (straight rays, one sound speed, the H0 value): slant range = c * twtt / 2;
the beam angle is relative to the array and the sector is roll-stabilised, so the
earth-frame angle is ``angle - roll`` (checked on the shared file: the mid-angle of every
ping equals the roll at ping time to 0.001 deg, and only ``angle - roll`` gives pings
whose across-track slope does not follow the roll). Pitch tilts the beam forward
(``along = vertical * sin(pitch)``); heave raises the head. Roll, pitch, heave and heading
are interpolated from the attitude packets, the position from the navigation packets, to
the H0 ping time. The sonar head's mounting offsets in the channel description (lever arm
and angles) are not applied: their axis conventions are not recorded in the file, so they
are reported in ``FileInfo.extra`` instead. Elevations are therefore relative to the sonar
head (no draft) and positions to the navigation reference point; the per-ping nav has the
interpolated position, roll, pitch and heading, and z = NaN (the head's depth is not recorded).
"""

from __future__ import annotations

import calendar
import ctypes
import os
import struct
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyxtf

from .base import FileInfo, PingBlock, Reader, ReaderError
from .georef import (
    beam_offsets_from_twtt,
    check_projected_epsg,
    interp_angle_deg,
    interp_linear,
    offsets_to_grid,
    utm_epsg,
)

__all__ = ["XTFReader", "decode_bth0"]

#: File scans kept per reader (they hold the navigation and attitude series).
_SCAN_CACHE = 4

_FILE_HEADER_SIZE = 1024
_PACKET = struct.Struct("<HBBHHHI")
_MAGIC = 0xFACE
_FILE_FORMAT = 123
_NAV, _ATTITUDE = 107, 3
_BATHY_TYPES = (65, 68)
_PING_HEADER_SIZE = ctypes.sizeof(pyxtf.XTFPingHeader)  # 256
_NAV_SIZE = ctypes.sizeof(pyxtf.XTFPosRawNavigation)
_ATT_SIZE = ctypes.sizeof(pyxtf.XTFAttitudeData)
_H0_POINTS_OFFSET = 4 + 12 + 12 + 4 * 3 + 4 * 9 + 4 + 4 * 7 + 4 + 2  # 114: u16 points ends H0
_DETECTED = 0b1100
_BATHY_CHANNEL = 3  # XTF CHANINFO TypeOfChannel of a bathymetry channel


@dataclass
class BTH0Ping:
    """One decoded R2Sonic ``BTH0`` packet (SI units)."""

    model: str
    serial: str
    time_s: float
    ping_number: int
    sound_speed_mps: float
    frequency_hz: float
    twtt_s: np.ndarray
    angle_rad: np.ndarray
    quality: np.ndarray | None


def decode_bth0(buf: bytes, offset: int = 0) -> BTH0Ping:
    """Decode the R2Sonic ``BTH0`` packet starting at ``buf[offset]`` (layout: module doc).

    Raises ValueError for a buffer that is not a complete, consistent BTH0 packet.
    """
    if buf[offset : offset + 4] != b"BTH0":
        raise ValueError("no 'BTH0' tag")
    if len(buf) < offset + 12:
        raise ValueError("BTH0 header cut short")
    (size,) = struct.unpack_from(">I", buf, offset + 4)
    end = offset + size
    if size < 12 or end > len(buf):
        raise ValueError(f"BTH0 size {size} does not fit the {len(buf) - offset} bytes")
    pos = offset + 12
    sections: dict[bytes, int] = {}
    while pos + 4 <= end:
        name, ssize = struct.unpack_from(">2sH", buf, pos)
        if ssize < 4 or pos + ssize > end:
            raise ValueError(f"BTH0 section {name!r} has an invalid size {ssize}")
        sections.setdefault(name, pos)
        pos += ssize
    if b"H0" not in sections:
        raise ValueError("BTH0 without an H0 section")
    h = sections[b"H0"] + 4
    model, serial = struct.unpack_from(">12s12s", buf, h)
    t_s, t_ns, ping_no = struct.unpack_from(">III", buf, h + 24)
    _period, sound_speed, freq = struct.unpack_from(">3f", buf, h + 36)
    (n,) = struct.unpack_from(">H", buf, sections[b"H0"] + _H0_POINTS_OFFSET)
    if b"R0" not in sections:
        raise ValueError("BTH0 without R0 ranges")
    r = sections[b"R0"] + 4
    (r_scale,) = struct.unpack_from(">f", buf, r)
    ranges = np.frombuffer(buf, ">u2", n, r + 4).astype(np.float64)
    twtt = np.where(ranges > 0, ranges * r_scale, np.nan)
    if b"A2" in sections:
        a = sections[b"A2"] + 4
        first, a_scale = struct.unpack_from(">2f", buf, a)
        steps = np.frombuffer(buf, ">u2", n, a + 32).astype(np.int64)
        angle = first + np.cumsum(steps) * np.float64(a_scale)
    elif b"A0" in sections:
        a = sections[b"A0"] + 4
        first, last = struct.unpack_from(">2f", buf, a)
        angle = np.linspace(first, last, n)
    else:
        raise ValueError("BTH0 without A0/A2 beam angles")
    quality = None
    if b"Q0" in sections:
        q = sections[b"Q0"] + 4
        words = np.frombuffer(buf, ">u4", (n + 7) // 8, q)
        nib = (words[:, None] >> (28 - 4 * np.arange(8, dtype=np.uint32))) & 0xF
        quality = nib.reshape(-1)[:n].astype(np.uint8)
    return BTH0Ping(
        model=model.split(b"\x00", 1)[0].decode("ascii", "replace"),
        serial=serial.split(b"\x00", 1)[0].decode("ascii", "replace"),
        time_s=t_s + t_ns * 1e-9,
        ping_number=int(ping_no),
        sound_speed_mps=float(sound_speed),
        frequency_hz=float(freq),
        twtt_s=twtt,
        angle_rad=np.asarray(angle, dtype=np.float64),
        quality=quality,
    )


def _offsets(chan) -> dict:
    """The bathymetry channel's mounting offsets (XTF CHANINFO), as recorded."""
    names = ("OffsetX", "OffsetY", "OffsetZ", "OffsetYaw", "OffsetPitch", "OffsetRoll")
    keys = ("x_m", "y_m", "z_m", "yaw_deg", "pitch_deg", "roll_deg")
    return {k: round(float(getattr(chan, n)), 4) for k, n in zip(keys, names, strict=True)}


def _day_epoch(cache: dict, y: int, m: int, d: int) -> float:
    key = (y, m, d)
    if key not in cache:
        try:
            cache[key] = float(calendar.timegm((y, m, d, 0, 0, 0)))
        except (ValueError, OverflowError):
            cache[key] = np.nan
    return cache[key]


@dataclass
class _Scan:
    header: pyxtf.XTFFileHeader
    data_start: int
    n_pings: int
    max_beams: int
    first_ping: BTH0Ping | None
    nav: np.ndarray  # (n, 3): t, lon, lat
    att: np.ndarray  # (n, 5): t, roll, pitch, heave, heading
    ping_header_nav: np.ndarray  # (pings, 7): t, lon, lat, roll, pitch, heave, heading


class XTFReader(Reader):
    """Reader of XTF files with R2Sonic ``BTH0`` bathymetry (see the module docstring).

    Args:
        epsg: projected CRS to place the soundings in; default None = the WGS 84 UTM zone of
            the first navigation fix.
        max_nav_gap_s: how far (s) navigation/attitude may be extrapolated beyond the first
            or last sample; pings further out get NaN positions.
    """

    name = "xtf"
    suffixes = (".xtf",)

    def __init__(self, epsg: int | None = None, max_nav_gap_s: float = 2.0):
        self.epsg = check_projected_epsg(epsg) if epsg is not None else None
        self.max_nav_gap_s = float(max_nav_gap_s)
        self._scans: dict = {}

    # -- framing --------------------------------------------------------------------------

    @staticmethod
    def _data_start(head: bytes) -> int | None:
        """Byte offset of the first packet, or None if ``head`` is not an XTF file header."""
        if len(head) < _FILE_HEADER_SIZE or head[0] != _FILE_FORMAT:
            return None
        fh = pyxtf.XTFFileHeader.from_buffer_copy(head[:_FILE_HEADER_SIZE])
        n_ch = (
            fh.NumberOfSonarChannels
            + fh.NumberOfBathymetryChannels
            + fh.NumberOfSnippetChannels
            + fh.NumberOfEchoStrengthChannels
            + fh.NumberOfInterferometryChannels
        )
        extra = max(0, n_ch - 6)
        return _FILE_HEADER_SIZE * (1 + (extra + 7) // 8)

    def sniff(self, path: Path) -> bool:
        try:
            with open(path, "rb") as f:
                head = f.read(_FILE_HEADER_SIZE)
                start = self._data_start(head)
                if start is None:
                    return False
                f.seek(start)
                first = f.read(2)
        except OSError:
            return False
        return first == b"" or (len(first) == 2 and struct.unpack("<H", first)[0] == _MAGIC)

    def _packets(self, path: Path, *, want, warn: bool) -> Iterator[tuple]:
        """Yield ``(offset, header_type, packet_bytes)`` for every complete packet.

        ``want(header_type)`` says whether to read the packet's bytes (else ``b""``).
        """
        size = self._check_file(path)
        with open(path, "rb") as f:
            start = self._data_start(f.read(_FILE_HEADER_SIZE))
            if start is None:
                raise ReaderError(path, "not an XTF file (no XTF file header: byte 0 != 123)")
            pos = start
            f.seek(pos)
            while pos < size:
                head = f.read(_PACKET.size)
                if len(head) < _PACKET.size:
                    self._truncated(path, pos, size - pos, "packet header", warn)
                    return
                magic, htype, _sub, _nch, _r1, _r2, n = _PACKET.unpack(head)
                if magic != _MAGIC or n < _PACKET.size:
                    raise ReaderError(
                        path, f"corrupt XTF packet at byte {pos} (magic {magic:#06x}, {n} bytes)"
                    )
                if pos + n > size:
                    self._truncated(path, pos, size - pos, f"packet (type {htype})", warn)
                    return
                if want(htype):
                    body = head + f.read(n - _PACKET.size)
                else:
                    f.seek(n - _PACKET.size, os.SEEK_CUR)
                    body = b""
                yield pos, htype, body
                pos += n

    @staticmethod
    def _truncated(path: Path, offset: int, dropped: int, what: str, warn: bool) -> None:
        if warn:
            warnings.warn(
                f"{path}: truncated XTF file: the {what} at byte {offset} is incomplete; "
                f"dropped the last {dropped} bytes (one partial packet)",
                stacklevel=4,
            )

    def _bth0(self, path: Path, pos: int, pk: bytes) -> BTH0Ping:
        off = _PING_HEADER_SIZE if pk[_PING_HEADER_SIZE : _PING_HEADER_SIZE + 4] == b"BTH0" else -1
        if off < 0:
            off = pk.find(b"BTH0", _PACKET.size)
        try:
            if off < 0:
                raise ValueError("no 'BTH0' record in the bathymetry packet")
            return decode_bth0(pk, off)
        except (ValueError, struct.error) as e:
            raise ReaderError(path, f"bad R2Sonic bathymetry packet at byte {pos}: {e}") from e

    def _scan(self, path: Path) -> _Scan:
        path = Path(path)
        key = self._scan_key(path)
        if key in self._scans:
            return self._scans[key]
        with open(path, "rb") as f:
            head = f.read(_FILE_HEADER_SIZE)
        start = self._data_start(head)
        if start is None:
            raise ReaderError(path, "not an XTF file (no XTF file header: byte 0 != 123)")
        header = pyxtf.XTFFileHeader.from_buffer_copy(head)
        days: dict = {}
        nav, att, phn = [], [], []
        n_pings = 0
        max_beams = 0
        first_ping = None
        for pos, htype, pk in self._packets(
            path, want=lambda t: t in (_NAV, _ATTITUDE, *_BATHY_TYPES), warn=False
        ):
            if htype == _NAV and len(pk) >= _NAV_SIZE:
                p = pyxtf.XTFPosRawNavigation.from_buffer_copy(pk[:_NAV_SIZE])
                t = _day_epoch(days, p.Year, p.Month, p.Day) + (
                    p.Hour * 3600 + p.Minute * 60 + p.Second + p.Microsecond * 1e-4
                )
                nav.append((t, p.RawXcoordinate, p.RawYcoordinate))
            elif htype == _ATTITUDE and len(pk) >= _ATT_SIZE:
                a = pyxtf.XTFAttitudeData.from_buffer_copy(pk[:_ATT_SIZE])
                t = _day_epoch(days, a.Year, a.Month, a.Day) + (
                    a.Hour * 3600 + a.Minute * 60 + a.Second + a.Millisecond * 1e-3
                )
                att.append((t, a.Roll, a.Pitch, a.Heave, a.Heading))
            elif htype in _BATHY_TYPES:
                if len(pk) < _PING_HEADER_SIZE:
                    raise ReaderError(path, f"bathymetry packet at byte {pos} is too short")
                ping = self._bth0(path, pos, pk)
                if first_ping is None:
                    first_ping = ping
                ph = pyxtf.XTFPingHeader.from_buffer_copy(pk[:_PING_HEADER_SIZE])
                phn.append(
                    (
                        ping.time_s,
                        ph.SensorXcoordinate,
                        ph.SensorYcoordinate,
                        ph.SensorRoll,
                        ph.SensorPitch,
                        ph.Heave,
                        ph.SensorHeading,
                    )
                )
                max_beams = max(max_beams, ping.twtt_s.size)
                n_pings += 1
        scan = _Scan(
            header=header,
            data_start=start,
            n_pings=n_pings,
            max_beams=max_beams,
            first_ping=first_ping,
            nav=np.array(nav, dtype=np.float64).reshape(-1, 3),
            att=np.array(att, dtype=np.float64).reshape(-1, 5),
            ping_header_nav=np.array(phn, dtype=np.float64).reshape(-1, 7),
        )
        self._scans[key] = scan
        while len(self._scans) > _SCAN_CACHE:  # oldest first
            self._scans.pop(next(iter(self._scans)))
        return scan

    def _positions(self, path: Path, scan: _Scan):
        """(t, lon, lat) samples: the navigation packets, else the ping headers' positions."""
        if len(scan.nav):
            return scan.nav[:, 0], scan.nav[:, 1], scan.nav[:, 2]
        if scan.header.NavUnits != 3:
            raise ReaderError(
                path, "no navigation packets and the ping headers' positions are not lat/lon"
            )
        p = scan.ping_header_nav
        return p[:, 0], p[:, 1], p[:, 2]

    def _epsg_for(self, path: Path, scan: _Scan) -> int:
        if self.epsg is not None:
            return self.epsg
        _t, lon, lat = self._positions(path, scan)
        ok = np.flatnonzero(np.isfinite(lon) & np.isfinite(lat) & ((lon != 0) | (lat != 0)))
        if ok.size == 0:
            raise ReaderError(path, "no valid navigation fix: cannot choose a UTM zone")
        return utm_epsg(lon[ok[0]], lat[ok[0]])

    # -- Reader API -----------------------------------------------------------------------

    def info(self, path: Path) -> FileInfo:
        path = Path(path)
        scan = self._scan(path)
        if scan.n_pings == 0:
            raise ReaderError(path, "XTF file holds no R2Sonic bathymetry packets (type 65/68)")
        h = scan.header
        ping = scan.first_ping
        bathy = next((c for c in h.ChanInfo if c.TypeOfChannel == _BATHY_CHANNEL), None)
        program = h.RecordingProgramName.split(b"\x00", 1)[0].decode("ascii", "replace")
        version = h.RecordingProgramVersion.split(b"\x00", 1)[0].decode("ascii", "replace")
        return FileInfo(
            sonar=f"R2Sonic {ping.model}".strip(),
            epsg=self._epsg_for(path, scan),
            n_beams=scan.max_beams,
            extra={
                "format": "XTF",
                "recording_program": f"{program} {version}".strip(),
                "sonar_serial": ping.serial,
                "frequency_hz": ping.frequency_hz,
                "pings": scan.n_pings,
                "nav_packets": len(scan.nav),
                "attitude_packets": len(scan.att),
                **({"head_offsets_not_applied": _offsets(bathy)} if bathy is not None else {}),
            },
        )

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        path = Path(path)
        self._check_chunk(chunk_pings)
        scan = self._scan(path)
        if scan.n_pings == 0:
            raise ReaderError(path, "XTF file holds no R2Sonic bathymetry packets (type 65/68)")
        epsg = self._epsg_for(path, scan)
        nav_t, nav_lon, nav_lat = self._positions(path, scan)
        if len(scan.att):
            a = scan.att
            att_t, roll, pitch, heave, heading = a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4]
        else:
            p = scan.ping_header_nav
            att_t, roll, pitch, heave, heading = p[:, 0], p[:, 3], p[:, 4], p[:, 5], p[:, 6]
        gap = self.max_nav_gap_s

        def at(t):
            lon = interp_angle_deg(t, nav_t, nav_lon, max_extrapolate_s=gap)
            lon = (lon + 180.0) % 360.0 - 180.0
            lat = interp_linear(t, nav_t, nav_lat, max_extrapolate_s=gap)
            r = interp_linear(t, att_t, roll, max_extrapolate_s=gap)
            p = interp_linear(t, att_t, pitch, max_extrapolate_s=gap)
            hv = interp_linear(t, att_t, heave, max_extrapolate_s=gap)
            hd = interp_angle_deg(t, att_t, heading, max_extrapolate_s=gap)
            return lon, lat, r, p, hv, hd

        pings: list[BTH0Ping] = []
        k = 0
        for pos, htype, pk in self._packets(path, want=lambda t: t in _BATHY_TYPES, warn=True):
            if htype not in _BATHY_TYPES:
                continue
            pings.append(self._bth0(path, pos, pk))
            k += 1
            if len(pings) == chunk_pings:
                yield self._block(pings, k - len(pings), scan.max_beams, epsg, at)
                pings = []
        if pings:
            yield self._block(pings, k - len(pings), scan.max_beams, epsg, at)

    @staticmethod
    def _block(pings: list[BTH0Ping], first: int, n_beams: int, epsg: int, at) -> PingBlock:
        n = len(pings)
        twtt = np.full((n, n_beams), np.nan)
        angle = np.full((n, n_beams), np.nan)
        for i, p in enumerate(pings):
            m = p.twtt_s.size
            tt = p.twtt_s
            if p.quality is not None:
                tt = np.where((p.quality & _DETECTED) != 0, tt, np.nan)
            twtt[i, :m] = tt
            angle[i, :m] = p.angle_rad
        t = np.array([p.time_s for p in pings])
        ss = np.array([p.sound_speed_mps for p in pings])
        lon, lat, roll, pitch, heave, heading = at(t)
        along, across, down = beam_offsets_from_twtt(twtt, angle, ss, roll, pitch)
        x, y, x0, y0 = offsets_to_grid(lon, lat, heading, along, across, epsg)
        z = heave[:, None] - down
        xyz = np.stack([x, y, z], axis=-1)
        xyz[~np.isfinite(xyz).all(axis=-1)] = np.nan
        nav = np.stack([x0, y0, np.full(n, np.nan), roll, pitch, heading], axis=1)
        return PingBlock(
            xyz=xyz, time=t, nav=nav, ping_in_file=np.arange(first, first + n, dtype=np.int64)
        )
