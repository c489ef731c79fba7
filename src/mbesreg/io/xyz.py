"""NaviEdit per-beam XYZ export: the format the DotsonEast benchmark started from.

Tab-separated text (optionally gzip-compressed) with a header row::

    yyyy  mmddhhmm  ss.ss  Ping No  Beam No  X  Y  Z  Tide  Heading  Heave  Pitch  Roll

one row per beam with a bottom detection: X = easting, Y = northing (m, projected CRS),
Z = depth (m, positive DOWN), Heading/Pitch/Roll in degrees. Pings are the runs of
consecutive rows with the same ``Ping No`` (Kongsberg ping counters are 16-bit, so the
number may wrap from 65535 to 0; grouping by *change* handles that). Rows with a NaN or
unparseable field are dropped; a file that ends mid-row loses that row, with a warning.

An optional navigation sidecar ``<stem>.nav.csv`` (or ``.nav.csv.gz``) next to the export,
with columns ``ping_no,time,x,y,z,roll,pitch,heading`` (one row per ping, in ping order),
supplies the vehicle's position (the export itself only has the soundings); the survey
simulator writes one. Its rows are matched to the export's pings by ``ping_no``, walking both
in order: a ping without any sounding has a sidecar row but no export row, so matching by
position would shift every later ping onto its predecessor's navigation and time.
"""

from __future__ import annotations

import bisect
import gzip
import io
import itertools
import warnings
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from .base import NAV_FIELDS, FileInfo, PingBlock, Reader, ReaderError

__all__ = [
    "HEADER",
    "NaviEditXYZReader",
    "XYZWriter",
    "nav_sidecar_path",
    "write_nav_sidecar",
    "write_xyz",
]

HEADER = (
    "yyyy",
    "mmddhhmm",
    "ss.ss",
    "Ping No",
    "Beam No",
    "X",
    "Y",
    "Z",
    "Tide",
    "Heading",
    "Heave",
    "Pitch",
    "Roll",
)
_NAV_COLUMNS = ("ping_no", "time", "x", "y", "z", "roll", "pitch", "heading")
_GZIP_MAGIC = b"\x1f\x8b"


def _ping_groups(ping_no: np.ndarray) -> np.ndarray:
    """0-based ping index of each row: a new ping starts wherever ``Ping No`` changes."""
    change = np.ones(len(ping_no), dtype=bool)
    change[1:] = ping_no[1:] != ping_no[:-1]
    return np.cumsum(change) - 1


def _open_text(path: Path):
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic == _GZIP_MAGIC:
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="ascii", errors="replace")
    return open(path, encoding="ascii", errors="replace", newline="")


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".gz", ".xyz", ".txt"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    return name


def nav_sidecar_path(path: str | Path) -> Path | None:
    """The navigation sidecar of an export, if one exists next to it."""
    path = Path(path)
    for suffix in (".nav.csv", ".nav.csv.gz"):
        p = path.with_name(_stem(path) + suffix)
        if p.is_file():
            return p
    return None


def _epoch_seconds(yyyy: np.ndarray, mmddhhmm: np.ndarray, ss: np.ndarray) -> np.ndarray:
    """UTC epoch seconds from the export's three date/time columns (vectorised)."""
    yyyy = yyyy.astype(np.int64)
    v = mmddhhmm.astype(np.int64)
    month = v // 1_000_000
    day = (v // 10_000) % 100
    hour = (v // 100) % 100
    minute = v % 100
    years = (yyyy - 1970).astype("timedelta64[Y]")
    months = (
        np.datetime64("1970-01", "M")
        + years.astype("timedelta64[M]")
        + (month - 1).astype("timedelta64[M]")
    )
    days = months.astype("datetime64[D]") + (day - 1).astype("timedelta64[D]")
    secs = days.astype("datetime64[s]").astype(np.int64).astype(np.float64)
    return secs + hour * 3600.0 + minute * 60.0 + ss


class _NavCursor:
    """Matches the export's pings to the sidecar's rows by ping number, in order.

    The export's pings are a subsequence of the sidecar's (pings without soundings are
    missing from the export), and ping numbers wrap at 65536, so each ping takes the first
    sidecar row at or after the last match with its number. A ping with no such row gets
    no navigation (counted in ``missing``).
    """

    def __init__(self, table: np.ndarray):
        self.table = table
        self.row = 0
        self.missing = 0
        self._rows: dict[int, list[int]] = {}
        for j, p in enumerate(table[:, 0].tolist()):
            if np.isfinite(p):
                self._rows.setdefault(int(p), []).append(j)

    def match(self, ping_no: np.ndarray) -> np.ndarray:
        """Sidecar row of each ping (-1 where none), advancing the cursor."""
        out = np.full(len(ping_no), -1, dtype=np.int64)
        for k, p in enumerate(ping_no.tolist()):
            rows = self._rows.get(int(p), ())
            i = bisect.bisect_left(rows, self.row)
            if i < len(rows):
                out[k] = rows[i]
                self.row = rows[i] + 1
            else:
                self.missing += 1
        return out


class NaviEditXYZReader(Reader):
    """Reader of the NaviEdit per-beam XYZ export (see the module docstring).

    Args:
        n_beams: beams per ping of the sonar (400 for the EM2040 of DotsonEast); a
            ``Beam No`` outside ``0 .. n_beams - 1`` is an error naming the file.
        epsg: EPSG code of the export's projected CRS (the format does not record it).
        sonar: sonar name recorded in the cube.
        rows_per_read: text rows parsed per batch (memory bound).
    """

    name = "xyz"
    suffixes = (".xyz", ".xyz.gz", ".txt")

    def __init__(
        self,
        n_beams: int = 400,
        epsg: int | None = None,
        sonar: str = "unknown",
        rows_per_read: int = 400_000,
    ):
        self.n_beams = int(n_beams)
        self.epsg = epsg
        self.sonar = sonar
        self.rows_per_read = int(rows_per_read)

    def sniff(self, path: Path) -> bool:
        try:
            with _open_text(Path(path)) as f:
                first = f.readline(4096)
        except (OSError, EOFError, zlib.error, UnicodeError):
            return False
        cols = [c.strip() for c in first.strip().split("\t")]
        return "Ping No" in cols and "Beam No" in cols and "X" in cols

    def info(self, path: Path) -> FileInfo:
        return FileInfo(sonar=self.sonar, epsg=self.epsg, n_beams=self.n_beams)

    # -- reading --------------------------------------------------------------------------
    def _batches(self, path: Path) -> Iterator[pd.DataFrame]:
        """Parsed row batches (rows with a NaN or unparseable field dropped).

        A compressed stream that ends early, or a last row cut short, is read up to the last
        complete row with a warning saying what was dropped.
        """
        try:
            f = _open_text(path)
        except OSError as e:
            raise ReaderError(path, f"cannot open ({e.strerror or e})") from e
        with f:
            try:
                header = f.readline()
            except (EOFError, OSError, zlib.error) as e:
                raise ReaderError(path, f"cannot read the header ({e})") from e
            if not header:
                raise ReaderError(path, "file is empty")
            cols = [c.strip() for c in header.rstrip("\r\n").split("\t")]
            missing = [c for c in ("Ping No", "Beam No", "X", "Y", "Z") if c not in cols]
            if missing:
                raise ReaderError(
                    path, f"not a NaviEdit XYZ export (header lacks {', '.join(missing)})"
                )
            done = False
            while not done:
                lines: list[str] = []
                try:
                    for line in itertools.islice(f, self.rows_per_read):
                        lines.append(line)
                except (EOFError, OSError, zlib.error) as e:
                    warnings.warn(
                        f"{path}: compressed stream ends early ({e}); read the rows before it",
                        stacklevel=3,
                    )
                    done = True
                if len(lines) < self.rows_per_read:
                    done = True
                if lines and not lines[-1].endswith("\n"):
                    if lines[-1].count("\t") < len(cols) - 1:
                        warnings.warn(
                            f"{path}: file ends mid-row; dropped the incomplete last row "
                            f"({len(lines[-1])} characters)",
                            stacklevel=3,
                        )
                        lines.pop()
                if lines:
                    yield self._parse(path, "".join(lines), cols)

    def _parse(self, path: Path, text: str, cols: list[str]) -> pd.DataFrame:
        try:
            df = pd.read_csv(
                io.StringIO(text),
                sep="\t",
                header=None,
                names=cols,
                dtype=str,
                engine="c",
                on_bad_lines="skip",
            )
        except (pd.errors.ParserError, ValueError) as e:
            raise ReaderError(path, f"malformed rows ({e})") from e
        need = ["Ping No", "Beam No", "X", "Y", "Z"] + [
            c for c in ("yyyy", "mmddhhmm", "ss.ss") if c in df.columns
        ]
        num = df.apply(pd.to_numeric, errors="coerce")
        return num.dropna(subset=need)

    def read(self, path: Path, *, chunk_pings: int = 1000) -> Iterator[PingBlock]:
        path = Path(path)
        if not path.is_file():
            raise ReaderError(path, "file not found")
        if path.stat().st_size == 0:
            raise ReaderError(path, "file is empty")
        nav_table = self._load_nav(path)
        nav_cursor = _NavCursor(nav_table) if nav_table is not None else None
        carry = None
        n_done = 0
        for batch in self._batches(path):
            if carry is not None:
                batch = pd.concat([carry, batch], ignore_index=True)
            if not len(batch):
                continue
            group = _ping_groups(batch["Ping No"].to_numpy(np.int64))
            # keep the last ping back: it may continue in the next batch
            keep = group < group[-1]
            carry = batch[~keep].reset_index(drop=True)
            if keep.any():
                yield from self._blocks(
                    path, batch[keep], group[keep], n_done, chunk_pings, nav_cursor
                )
                n_done += int(group[keep][-1]) + 1
        if carry is not None and len(carry):
            yield from self._blocks(
                path, carry, np.zeros(len(carry), dtype=np.int64), n_done, chunk_pings, nav_cursor
            )
            n_done += 1
        if n_done == 0:
            raise ReaderError(path, "no soundings found (every row is empty, NaN or malformed)")
        if nav_cursor is not None and nav_cursor.missing:
            warnings.warn(
                f"{path}: {nav_cursor.missing} of {n_done} pings have no row in the navigation "
                f"sidecar {nav_sidecar_path(path)} (matched by ping_no, in order); their vehicle "
                "position is NaN",
                stacklevel=2,
            )

    def _blocks(self, path, df, group, first_ping, chunk_pings, nav_cursor):
        beam = df["Beam No"].to_numpy(np.int64)
        if beam.min() < 0 or beam.max() >= self.n_beams:
            raise ReaderError(
                path,
                f"beam number {int(beam.max() if beam.max() >= self.n_beams else beam.min())} "
                f"outside 0..{self.n_beams - 1} (set the survey's n_beams)",
            )
        n_pings = int(group[-1]) + 1
        x = df["X"].to_numpy(np.float64)
        y = df["Y"].to_numpy(np.float64)
        z = -df["Z"].to_numpy(np.float64)  # depth down -> elevation up
        starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
        first = df.iloc[starts]
        if {"yyyy", "mmddhhmm", "ss.ss"} <= set(df.columns):
            time = _epoch_seconds(
                first["yyyy"].to_numpy(), first["mmddhhmm"].to_numpy(), first["ss.ss"].to_numpy()
            )
        else:
            time = np.full(n_pings, np.nan)
        nav = np.full((n_pings, len(NAV_FIELDS)), np.nan)
        for k, col in ((3, "Roll"), (4, "Pitch"), (5, "Heading")):
            if col in df.columns:
                nav[:, k] = first[col].to_numpy(np.float64)
        ping_in_file = first_ping + np.arange(n_pings, dtype=np.int64)
        if nav_cursor is not None:
            rows = nav_cursor.match(first["Ping No"].to_numpy(np.int64))
            ok = rows >= 0
            nav[ok] = nav_cursor.table[rows[ok], 2:8]
            t = nav_cursor.table[rows[ok], 1]
            time[ok] = np.where(np.isfinite(t), t, time[ok])
        for a in range(0, n_pings, chunk_pings):
            b = min(a + chunk_pings, n_pings)
            sel = (group >= a) & (group < b)
            xyz = np.full((b - a, self.n_beams, 3), np.nan)
            g = group[sel] - a
            xyz[g, beam[sel], 0] = x[sel]
            xyz[g, beam[sel], 1] = y[sel]
            xyz[g, beam[sel], 2] = z[sel]
            yield PingBlock(xyz=xyz, time=time[a:b], nav=nav[a:b], ping_in_file=ping_in_file[a:b])

    def _load_nav(self, path: Path) -> np.ndarray | None:
        side = nav_sidecar_path(path)
        if side is None:
            return None
        try:
            df = pd.read_csv(side)
        except (OSError, pd.errors.ParserError, EOFError, zlib.error) as e:
            raise ReaderError(side, f"unreadable navigation sidecar ({e})") from e
        missing = [c for c in _NAV_COLUMNS if c not in df.columns]
        if missing:
            raise ReaderError(side, f"navigation sidecar lacks columns {', '.join(missing)}")
        return df[list(_NAV_COLUMNS)].to_numpy(np.float64)


# -- writing (used by the survey simulator) -------------------------------------------------
def _open_out(path: Path, text_mode_gzip: bool):
    if text_mode_gzip:
        raw = open(path, "wb")
        gz = gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=1, mtime=0, filename="")
        return io.TextIOWrapper(gz, encoding="ascii", newline="\n"), raw
    return open(path, "w", encoding="ascii", newline="\n"), None


def write_xyz(
    path: str | Path,
    *,
    time_s: np.ndarray,
    ping_no: np.ndarray,
    xyz_depth: np.ndarray,
    heading_deg: np.ndarray,
    heave_m: np.ndarray,
    pitch_deg: np.ndarray,
    roll_deg: np.ndarray,
    append: bool = False,
    handle=None,
) -> None:
    """Write pings as NaviEdit XYZ rows (one per beam with a sounding).

    ``xyz_depth`` is (pings, beams, 3) with x = easting, y = northing and z = DEPTH (m,
    positive down), NaN where a beam has no sounding; per-ping arrays have shape (pings,).
    Pass an open text ``handle`` (see :class:`XYZWriter`) to write a file in chunks.
    """
    valid = np.all(np.isfinite(xyz_depth), axis=2)
    pi, bi = np.nonzero(valid)
    t = np.asarray(time_s, dtype=np.float64)
    # centiseconds, rounded once so the seconds column never prints 60.00
    cs = np.round(t * 100.0).astype(np.int64)
    whole = (cs // 100).astype("datetime64[s]")
    frac = cs % 100
    years = whole.astype("datetime64[Y]").astype(np.int64) + 1970
    months = whole.astype("datetime64[M]").astype(np.int64) % 12 + 1
    days = (whole.astype("datetime64[D]") - whole.astype("datetime64[M]")).astype(np.int64) + 1
    sod = (whole - whole.astype("datetime64[D]")).astype(np.int64)
    hh, mm, ss = sod // 3600, (sod // 60) % 60, sod % 60
    mmddhhmm = np.char.zfill((months * 1_000_000 + days * 10_000 + hh * 100 + mm).astype(str), 8)
    sec = np.char.add(
        np.char.add(np.char.zfill(ss.astype(str), 2), "."), np.char.zfill(frac.astype(str), 2)
    )
    df = pd.DataFrame(
        {
            "yyyy": years[pi],
            "mmddhhmm": mmddhhmm[pi],
            "ss.ss": sec[pi],
            "Ping No": np.asarray(ping_no, dtype=np.int64)[pi],
            "Beam No": bi,
            "X": np.round(xyz_depth[pi, bi, 0], 3),
            "Y": np.round(xyz_depth[pi, bi, 1], 3),
            "Z": np.round(xyz_depth[pi, bi, 2], 3),
            "Tide": 0.0,
            "Heading": np.round(np.asarray(heading_deg)[pi], 3),
            "Heave": np.round(np.asarray(heave_m)[pi], 3),
            "Pitch": np.round(np.asarray(pitch_deg)[pi], 3),
            "Roll": np.round(np.asarray(roll_deg)[pi], 3),
        }
    )
    if handle is not None:
        df.to_csv(handle, sep="\t", header=False, index=False, lineterminator="\n")
        return
    path = Path(path)
    gz = path.name.endswith(".gz")
    f, raw = _open_out(path, gz)
    try:
        f.write("\t".join(HEADER) + "\n")
        df.to_csv(f, sep="\t", header=False, index=False, lineterminator="\n")
    finally:
        f.close()
        if raw is not None:
            raw.close()


class XYZWriter:
    """Chunked writer of one NaviEdit XYZ file (gzip when the name ends in ``.gz``).

    The gzip header carries no timestamp or name, so the same rows give the same bytes.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f, self._raw = _open_out(self.path, self.path.name.endswith(".gz"))
        self._f.write("\t".join(HEADER) + "\n")

    def write(self, **pings) -> None:
        write_xyz(self.path, handle=self._f, **pings)

    def close(self) -> None:
        self._f.close()
        if self._raw is not None:
            self._raw.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_nav_sidecar(path: str | Path, nav: pd.DataFrame) -> None:
    """Write the navigation sidecar (columns ``ping_no,time,x,y,z,roll,pitch,heading``)."""
    missing = [c for c in _NAV_COLUMNS if c not in nav.columns]
    if missing:
        raise ValueError(f"navigation table lacks columns {', '.join(missing)}")
    nav[list(_NAV_COLUMNS)].to_csv(path, index=False, float_format="%.4f", lineterminator="\n")
