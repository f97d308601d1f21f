"""KITTI raw drive reader: pykitti for the layout (calibration, file lists), own strict readers for the rest.

Layout (``docs/kitti.md``)::

    RAW_ROOT/<date>/calib_{cam_to_cam,velo_to_cam,imu_to_velo}.txt
    RAW_ROOT/<date>/<date>_drive_XXXX_sync/{image_02,velodyne_points,oxts}/data/ + timestamps.txt
    RAW_ROOT/<date>/<date>_drive_XXXX_extract/oxts/{data/*.txt,timestamps.txt}   (100 Hz OXTS, optional)

Every file is checked before pykitti sees it, so bad input raises a :class:`KittiInputError` subclass with one
line naming the file and what is wrong (pykitti's own errors name neither). Frames are identified by their
file number (``0000000042.png`` -> 42) and timestamp line (line k = frame k), never by list position.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .calibration import (
    CAM_TO_CAM,
    IMU_TO_VELO,
    VELO_TO_CAM,
    CalibrationError,
    KittiCalib,
    KittiInputError,
    load_calibration,
)

__all__ = [
    "CalibrationError",
    "KittiInputError",
    "DriveNotFoundError",
    "VelodyneError",
    "ImageError",
    "OxtsError",
    "TimestampError",
    "PoseFileError",
    "RawDrive",
    "find_drives",
    "open_drive",
    "read_velodyne",
    "read_image",
    "read_oxts_file",
    "read_oxts_dir",
    "read_timestamps",
    "check_increasing",
    "read_extract_oxts",
    "read_odometry_poses",
    "IMU_COLUMNS",
    "OXTS_FIELDS",
]

OXTS_FIELDS = (
    "lat",
    "lon",
    "alt",
    "roll",
    "pitch",
    "yaw",
    "vn",
    "ve",
    "vf",
    "vl",
    "vu",
    "ax",
    "ay",
    "az",
    "af",
    "al",
    "au",
    "wx",
    "wy",
    "wz",
    "wf",
    "wl",
    "wu",
    "pos_accuracy",
    "vel_accuracy",
    "navstat",
    "numsats",
    "posmode",
    "velmode",
    "orimode",
)
#: ax, ay, az (m/s^2, gravity included), wx, wy, wz (rad/s): body-frame IMU columns of an OXTS row.
IMU_COLUMNS = (11, 12, 13, 17, 18, 19)
DRIVE_RE = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_(\d{4})$")
_TS_RE = re.compile(r"^(\d{4}-\d{2}-\d{2}) (\d{2}:\d{2}:\d{2})(?:\.(\d{1,9}))?$")


class DriveNotFoundError(KittiInputError):
    """RAW_ROOT has no drive, or not the requested one, or a drive lacks a sensor folder."""


class VelodyneError(KittiInputError):
    """A velodyne ``.bin`` scan is empty, truncated (size not a multiple of 16 bytes) or non-finite."""


class ImageError(KittiInputError):
    """A PNG cannot be decoded, or images of one drive differ in size."""


class OxtsError(KittiInputError):
    """An OXTS file does not hold one line of 30 numbers."""


class TimestampError(KittiInputError):
    """A timestamps file is empty, has an empty or unparsable line, or (frame clocks) does not increase."""


class PoseFileError(KittiInputError):
    """An odometry ``poses/XX.txt`` file is missing, short, or has a line without 12 numbers."""


# ------------------------------------------------------------------------------------- file readers
def read_velodyne(path: str | Path) -> np.ndarray:
    """(P,4) float32 x, y, z (metres, velodyne frame: x forward, y left, z up), reflectance."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise VelodyneError(f"{path}: cannot read velodyne scan ({e.strerror})") from e
    if len(raw) == 0:
        raise VelodyneError(f"{path}: empty velodyne scan (0 bytes)")
    if len(raw) % 16:
        raise VelodyneError(
            f"{path}: {len(raw)} bytes is not a whole number of points "
            f"(16 bytes each: 4 float32 x y z r); truncated file?"
        )
    pts = np.frombuffer(raw, dtype=np.float32).reshape(-1, 4)
    if not np.isfinite(pts[:, :3]).all():
        raise VelodyneError(f"{path}: velodyne scan has non-finite coordinates (corrupt file?)")
    return pts


def read_image(path: str | Path) -> np.ndarray:
    """(H,W,3) uint8 RGB image (decoded with OpenCV)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: image file not found")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError(f"{path}: unreadable PNG (OpenCV cannot decode it; truncated or corrupt?)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_oxts_file(path: str | Path) -> np.ndarray:
    """(30,) float64 OXTS packet of one file (one line of 30 numbers, see :data:`OXTS_FIELDS`)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise OxtsError(f"{path}: cannot read OXTS file ({e})") from e
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if len(lines) != 1:
        raise OxtsError(f"{path}: OXTS file has {len(lines)} non-empty lines, expected 1 line of 30 numbers")
    parts = lines[0].split()
    if len(parts) != 30:
        raise OxtsError(f"{path}: OXTS line has {len(parts)} numbers, expected 30")
    try:
        row = np.array([float(x) for x in parts], dtype=np.float64)
    except ValueError as e:
        raise OxtsError(f"{path}: OXTS line has a value that is not a number ({e})") from e
    if not np.isfinite(row[:23]).all():
        raise OxtsError(f"{path}: OXTS line has non-finite values")
    return row


def frame_number(path: Path) -> int:
    """Frame number from a KITTI file name (``0000000042.png`` -> 42)."""
    try:
        return int(path.stem)
    except ValueError as e:
        raise KittiInputError(f"{path}: file name is not a frame number") from e


def read_oxts_dir(data_dir: str | Path, files: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame numbers (K,) int64 and packets (K,30) float64 of every ``*.txt`` in an ``oxts/data`` folder."""
    paths = [Path(f) for f in files] if files is not None else sorted(Path(data_dir).glob("*.txt"))
    nums = np.array([frame_number(p) for p in paths], dtype=np.int64)
    return nums, _read_oxts_files(paths)


def _read_oxts_files(paths: list[Path]) -> np.ndarray:
    """(K,30) packets of ``paths``: one parse of all files when every file is one line of 30 numbers (3x
    faster on a drive's 100 Hz extract than a parse per file), else :func:`read_oxts_file` per file, which
    raises naming the first bad file; the non-finite check names its file too."""
    tokens: list[str] = []
    try:
        for p in paths:
            text = p.read_text().strip()
            parts = text.split()
            if len(parts) != 30 or "\n" in text:
                raise ValueError(p)
            tokens += parts
        rows = np.array(tokens, dtype=np.float64).reshape(len(paths), 30)
    except (OSError, UnicodeDecodeError, ValueError):
        return np.array([read_oxts_file(p) for p in paths], dtype=np.float64).reshape(-1, 30)
    bad = np.nonzero(~np.isfinite(rows[:, :23]).all(axis=1))[0]
    if bad.size:
        raise OxtsError(f"{paths[int(bad[0])]}: OXTS line has non-finite values")
    return rows


def read_timestamps(path: str | Path) -> np.ndarray:
    """(K,) float64 seconds (POSIX epoch, the file's local clock read as UTC) from a KITTI timestamps file.

    Each line is ``YYYY-MM-DD HH:MM:SS.fffffffff`` (1-9 fractional digits; CRLF tolerated). An empty file,
    an empty line or an unparsable line raises :class:`TimestampError` naming the file and line.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise TimestampError(f"{path}: cannot read timestamps ({e})") from e
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # final newline
    if not lines:
        raise TimestampError(f"{path}: timestamps file is empty")
    secs = np.empty(len(lines), dtype="datetime64[s]")
    frac = np.zeros(len(lines), dtype=np.float64)
    stamps = []
    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            raise TimestampError(f"{path}: line {i + 1} is empty")
        mt = _TS_RE.match(line)
        if mt is None:
            raise TimestampError(
                f"{path}: line {i + 1} is not a timestamp 'YYYY-MM-DD HH:MM:SS.fffffffff': {line[:48]!r}"
            )
        stamps.append(f"{mt.group(1)}T{mt.group(2)}")
        if mt.group(3):
            frac[i] = int(mt.group(3)) / 10 ** len(mt.group(3))
    try:
        secs[:] = np.array(stamps, dtype="datetime64[s]")
    except ValueError:
        for i, s in enumerate(stamps):
            try:
                np.datetime64(s, "s")
            except ValueError as e:
                raise TimestampError(f"{path}: line {i + 1} has an invalid date/time {s!r}") from e
        raise
    return secs.astype(np.int64).astype(np.float64) + frac


def check_increasing(t: np.ndarray, path: str | Path) -> None:
    """Raise :class:`TimestampError` naming ``path`` and the line where ``t`` stops strictly increasing."""
    d = np.diff(np.asarray(t, dtype=np.float64))
    bad = np.nonzero(~(d > 0))[0]
    if bad.size:
        k = int(bad[0])
        raise TimestampError(
            f"{path}: timestamps not increasing at line {k + 2} "
            f"({t[k + 1]:.6f} s after {t[k]:.6f} s on line {k + 1})"
        )


def read_extract_oxts(oxts_dir: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """100 Hz extract OXTS: times (M,) s, packets (M,30), warnings. Line k of timestamps = k-th data file.

    Duplicate / decreasing stamps are kept (``imu_sync.resample_imu`` aligns by time); a count mismatch
    between ``timestamps.txt`` and ``data/`` keeps the common prefix and warns.
    """
    d = Path(oxts_dir)
    ts_path = d / "timestamps.txt"
    if not ts_path.is_file():
        raise DriveNotFoundError(f"{ts_path}: extract OXTS timestamps missing")
    t = read_timestamps(ts_path)
    files = sorted((d / "data").glob("*.txt"))
    if not files:
        raise DriveNotFoundError(f"{d / 'data'}: extract OXTS folder has no data files")
    nums, rows = read_oxts_dir(d / "data", [str(f) for f in files])
    warnings: list[str] = []
    ok = nums < len(t)
    if not ok.all() or len(nums) != len(t):
        warnings.append(
            f"{d}: {len(files)} OXTS files but {len(t)} timestamps; using the {int(ok.sum())} "
            f"files with a timestamp line"
        )
    return t[nums[ok]], rows[ok], warnings


def read_odometry_poses(path: str | Path) -> np.ndarray:
    """(K,4,4) ``T_w_cam0`` from an official odometry ``poses/XX.txt`` (12 numbers a line, row-major 3x4)."""
    path = Path(path)
    if not path.is_file():
        raise PoseFileError(f"{path}: odometry pose file not found")
    out = []
    for i, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            raise PoseFileError(f"{path}: line {i + 1} is empty")
        try:
            vals = [float(x) for x in line.split()]
        except ValueError as e:
            raise PoseFileError(f"{path}: line {i + 1} has a value that is not a number") from e
        if len(vals) != 12:
            raise PoseFileError(f"{path}: line {i + 1} has {len(vals)} numbers, expected 12")
        T = np.eye(4)
        T[:3, :] = np.reshape(vals, (3, 4))
        out.append(T)
    if not out:
        raise PoseFileError(f"{path}: odometry pose file is empty")
    return np.stack(out)


# ------------------------------------------------------------------------------------------- drives
@dataclass(frozen=True)
class DriveRef:
    """A raw drive found under RAW_ROOT: ``name`` = ``<date>_drive_XXXX``."""

    root: Path
    name: str

    @property
    def date(self) -> str:
        return self.name[:10]

    @property
    def number(self) -> str:
        return self.name.split("_drive_")[1]

    @property
    def sync_dir(self) -> Path:
        return self.root / self.date / f"{self.name}_sync"

    @property
    def extract_oxts_dir(self) -> Path:
        return self.root / self.date / f"{self.name}_extract" / "oxts"


def normalize_drive_name(name: str) -> str:
    """``2011_09_26_drive_0052[_sync]`` -> ``2011_09_26_drive_0052`` (raises for other names)."""
    n = name.strip().rstrip("/").split("/")[-1]
    for suffix in ("_sync", "_extract"):
        if n.endswith(suffix):
            n = n[: -len(suffix)]
    if not DRIVE_RE.match(n):
        raise DriveNotFoundError(f"{name}: not a KITTI raw drive name (expected YYYY_MM_DD_drive_NNNN)")
    return n


def find_drives(raw_root: str | Path) -> list[DriveRef]:
    """Every ``<date>/<date>_drive_XXXX_sync`` folder under RAW_ROOT (sorted); raises when there is none."""
    root = Path(raw_root)
    if not root.is_dir():
        raise DriveNotFoundError(f"{root}: RAW_ROOT is not a directory")
    out = []
    for date_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for d in sorted(date_dir.glob(f"{date_dir.name}_drive_*_sync")):
            name = d.name[: -len("_sync")]
            if d.is_dir() and DRIVE_RE.match(name):
                out.append(DriveRef(root, name))
    if not out:
        raise DriveNotFoundError(
            f"{root}: no KITTI raw drive found (expected <date>/<date>_drive_NNNN_sync/)"
        )
    return out


#: Stands for RAW_ROOT in the warnings a store keeps (``attrs["warnings"]``); the build's summary
#: replaces it with the root the user gave.
RAW_ROOT_TOKEN = "<raw root>"


def complete_drives(raw_root: str | Path, camera: str = "image_02") -> list[str]:
    """The drives under RAW_ROOT that have what a build reads first: the three calibration files of their
    date and a ``<camera>/data`` folder (the rest is checked when the drive is opened)."""
    try:
        refs = find_drives(raw_root)
    except DriveNotFoundError:
        return []
    return [
        r.name
        for r in refs
        if all((r.sync_dir.parent / f).is_file() for f in (CAM_TO_CAM, VELO_TO_CAM, IMU_TO_VELO))
        and (r.sync_dir / camera / "data").is_dir()
    ]


@dataclass
class RawDrive:
    """One opened KITTI raw ``_sync`` drive (checked calibration, file lists, clocks and OXTS).

    ``timestamps`` is indexed by frame number (line k = frame k) and comes from ``timestamp_source``
    (``image_02/timestamps.txt``, else ``oxts/timestamps.txt``). ``oxts`` rows are indexed by frame number
    through ``oxts_frames``.
    """

    ref: DriveRef
    calib: KittiCalib
    image_files: dict[int, Path]
    velo_files: dict[int, Path]
    oxts_frames: np.ndarray
    oxts: np.ndarray
    oxts_timestamps: np.ndarray
    timestamps: np.ndarray
    timestamp_source: str
    camera: str = "image_02"
    warnings: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.ref.name

    @property
    def sync_dir(self) -> Path:
        return self.ref.sync_dir

    def oxts_rows(self, frames: np.ndarray) -> np.ndarray:
        """(len(frames),30) OXTS packets of the given frame numbers."""
        pos = {int(f): i for i, f in enumerate(self.oxts_frames)}
        return self.oxts[[pos[int(f)] for f in frames]]

    def select_frames(self, start: int | None = None, end: int | None = None) -> tuple[np.ndarray, list[str]]:
        """Frame numbers in ``[start, end]`` (inclusive, None = open) that have every sensor, and warnings.

        Sensors: camera PNG, velodyne scan, OXTS packet and a frame timestamp line. When some frames lack
        one, the warning names the first missing file.
        """
        cam = f"{self.camera}/data"
        sensors: dict[str, set[int]] = {
            cam: set(self.image_files),
            "velodyne_points/data": set(self.velo_files),
            "oxts/data": set(int(f) for f in self.oxts_frames),
            self.timestamp_source: set(range(len(self.timestamps))),
        }
        union = set().union(*sensors.values())
        lo = min(union) if start is None else start
        hi = max(union) if end is None else end
        in_range = {f for f in union if lo <= f <= hi}
        common = sorted(f for f in in_range if all(f in s for s in sensors.values()))
        warnings: list[str] = []
        if not common:
            counts = ", ".join(f"{k}: {len(v)}" for k, v in sensors.items())
            raise DriveNotFoundError(f"{self.sync_dir}: no frame in [{lo}, {hi}] has every sensor ({counts})")
        missing = sorted(in_range - set(common))
        if missing:
            f = missing[0]
            first = next(self._expected_path(k, f) for k, s in sensors.items() if f not in s)
            warnings.append(
                f"{len(missing)} of {len(in_range)} frames lack a sensor and are "
                f"skipped; first missing file: {RAW_ROOT_TOKEN}/{first}"
            )
        if end is not None and max(union) < end:
            warnings.append(f"manifest range ends at frame {end} but the drive's last frame is {max(union)}")
        return np.array(common, dtype=np.int64), warnings

    def _expected_path(self, sensor: str, frame: int) -> str:
        if sensor.endswith("timestamps.txt"):
            return f"{self._rel(self.sync_dir / sensor)} line {frame + 1}"
        ext = ".png" if sensor.startswith("image_") else ".bin" if sensor.startswith("velodyne") else ".txt"
        return self._rel(self.sync_dir / sensor / f"{frame:010d}{ext}")

    def _rel(self, path: Path) -> str:
        """``path`` relative to the raw root: stored warnings must not depend on where the data lies."""
        return path.relative_to(self.ref.root).as_posix()

    def imu_series(self) -> tuple[np.ndarray, np.ndarray, str, list[str]]:
        """IMU times (M,) s, readings (M,6) (:data:`IMU_COLUMNS`), source name and warnings.

        ``oxts_extract_100hz`` from ``<drive>_extract/oxts`` when that folder exists, else the drive's own
        synced OXTS (``oxts_sync_10hz``).
        """
        ex = self.ref.extract_oxts_dir
        if ex.is_dir():
            t, rows, w = read_extract_oxts(ex)
            return t, rows[:, IMU_COLUMNS], "oxts_extract_100hz", w
        ok = self.oxts_frames < len(self.oxts_timestamps)
        t = self.oxts_timestamps[self.oxts_frames[ok]]
        w = [f"no {RAW_ROOT_TOKEN}/{self._rel(ex)} folder: IMU from the 10 Hz synced OXTS (oxts_sync_10hz)"]
        return t, self.oxts[ok][:, IMU_COLUMNS], "oxts_sync_10hz", w


def open_drive(raw_root: str | Path, name: str, camera: str = "image_02") -> RawDrive:
    """Open and check a raw drive (``2011_09_26_drive_0052``): calibration, file lists, clocks, OXTS."""
    from .pykitti_raw import raw_loader

    ref = DriveRef(Path(raw_root), normalize_drive_name(name))
    if not ref.sync_dir.is_dir():
        raise DriveNotFoundError(f"{ref.sync_dir}: raw drive not found under {raw_root}")
    calib = load_calibration(ref.sync_dir.parent)  # checks every key pykitti reads
    oxts_ts_path = ref.sync_dir / "oxts" / "timestamps.txt"
    if not oxts_ts_path.is_file():
        raise DriveNotFoundError(f"{oxts_ts_path}: OXTS timestamps missing")
    oxts_t = read_timestamps(oxts_ts_path)
    cam_ts_path = ref.sync_dir / camera / "timestamps.txt"
    if cam_ts_path.is_file():
        frame_t, ts_source = read_timestamps(cam_ts_path), f"{camera}/timestamps.txt"
        check_increasing(frame_t, cam_ts_path)
    else:
        frame_t, ts_source = oxts_t, "oxts/timestamps.txt"
        check_increasing(frame_t, oxts_ts_path)
    oxts_files = sorted((ref.sync_dir / "oxts" / "data").glob("*.txt"))
    oxts_frames, oxts = read_oxts_dir(ref.sync_dir / "oxts" / "data", [str(f) for f in oxts_files])
    try:  # the layout through pykitti (its parsers only see files checked above)
        ds = raw_loader()(str(ref.root), ref.date, ref.number, dataset="sync")
    except Exception as e:  # noqa: BLE001 - pykitti raises bare ValueError/KeyError without file names
        raise KittiInputError(
            f"{ref.sync_dir}: pykitti cannot read the drive ({type(e).__name__}: {e})"
        ) from e
    cam_idx = int(camera[-1])
    cam_files = getattr(ds, f"cam{cam_idx}_files")
    images = {frame_number(Path(f)): Path(f) for f in cam_files}
    velo = {frame_number(Path(f)): Path(f) for f in ds.velo_files}
    return RawDrive(
        ref=ref,
        calib=calib,
        image_files=images,
        velo_files=velo,
        oxts_frames=oxts_frames,
        oxts=oxts,
        oxts_timestamps=oxts_t,
        timestamps=frame_t,
        timestamp_source=ts_source,
        camera=camera,
    )
