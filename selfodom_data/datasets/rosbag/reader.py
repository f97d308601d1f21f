"""Open a recording with ``rosbags`` (ROS1 ``.bag``, a ROS2 bag folder, or a bare ``.mcap`` / ``.db3``)
and read its topics, with checks: the topic exists, has the expected message type, its stamps increase,
its messages decode. Every problem raises :class:`~.rig.RosbagError` with one line naming the bag.

Stamps are integer nanoseconds of the clock the rig file picks: ``header`` (the sensor's stamps, as the
driver set them) or ``bag`` (the recorder's receive time, which includes transport latency).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .messages import MessageError, stamp_ns
from .rig import RosbagError

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def check_bag_path(path: str | Path) -> Path:
    """The bag path as ``rosbags`` opens it; raises when it is neither a bag file nor a ROS2 bag folder."""
    p = Path(path)
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise RosbagError(f"{p}: a folder but not a ROS2 bag (no metadata.yaml)")
        return p
    if not p.is_file():
        raise RosbagError(f"{p}: bag not found")
    if p.suffix not in BAG_SUFFIXES:
        raise RosbagError(f"{p}: not a bag ({', '.join(BAG_SUFFIXES)} or a ROS2 bag folder)")
    return p


def sequence_name(path: str | Path) -> str:
    """The default sequence id of a bag: its file stem or folder name."""
    p = Path(path)
    return p.stem if p.suffix in BAG_SUFFIXES else p.name


class Bag:
    """One open recording. Use as a context manager; :meth:`messages` can run several times at once."""

    def __init__(self, path: str | Path):
        self.path = check_bag_path(path)
        self._readers: list[Any] = []
        self.reader = self._open()
        self.topics = {c.topic: c.msgtype for c in self.reader.connections}

    def _open(self) -> Any:
        try:
            from rosbags.highlevel import AnyReader
            from rosbags.typesys import Stores, get_typestore
        except ImportError:
            raise RosbagError(
                f"{self.path}: reading bags needs rosbags: pip install 'selfodom[rosbag]'"
            ) from None

        try:
            r = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            r.open()
        except Exception as e:  # noqa: BLE001 - rosbags raises many kinds for a damaged bag
            raise RosbagError(f"{self.path}: not a readable bag ({_why(e)})") from None
        self._readers.append(r)
        return r

    def require(self, topic: str, types: Sequence[str], role: str, rig: Path) -> str:
        """The message type of ``topic``; raises when it is missing or not one of ``types``."""
        if topic not in self.topics:
            have = ", ".join(sorted(self.topics)) or "none"
            raise RosbagError(f"{self.path}: no topic {topic} ({role} in {rig.name}; topics: {have})")
        t = self.topics[topic]
        if t not in types:
            raise RosbagError(f"{self.path}: topic {topic} is {t}, the {role} must be {' or '.join(types)}")
        return t

    def messages(self, topic: str, *, fresh: bool = False) -> Iterator[tuple[int, int, Any]]:
        """``(bag time ns, index, message)`` of ``topic`` in bag order; ``fresh``: on a reader of its own
        (to iterate two topics at once)."""
        r = self._open() if fresh else self.reader
        cons = [c for c in r.connections if c.topic == topic]
        i = -1
        try:
            for i, (con, t, raw) in enumerate(r.messages(connections=cons)):
                yield int(t), i, r.deserialize(raw, con.msgtype)
        except RosbagError:
            raise
        except Exception as e:  # noqa: BLE001 - a truncated or damaged bag fails while reading
            raise RosbagError(f"{self.path}: {topic}: message {i + 1} cannot be read ({_why(e)})") from None

    def series(
        self, topic: str, stamps: str, decode: Callable[[Any], Any], *, strict: bool = True
    ) -> tuple[np.ndarray, list[Any]]:
        """Every message of ``topic``: stamps (int64 ns of the ``stamps`` clock) and ``decode(msg)``.
        The stamps must increase (``strict``: strictly; else duplicates are allowed)."""
        ts, vals = [], []
        for t_bag, i, msg in self.messages(topic):
            try:
                ts.append(t_bag if stamps == "bag" else stamp_ns(msg))
                vals.append(decode(msg))
            except MessageError as e:
                raise RosbagError(f"{self.path}: {topic}: message {i + 1}: {e}") from None
        t = np.asarray(ts, dtype=np.int64)
        check_increasing(t, f"{self.path}: {topic}", stamps, strict)
        return t, vals

    def close(self) -> None:
        for r in self._readers:
            try:
                r.close()
            except Exception:  # noqa: BLE001, S110 - closing a damaged bag
                pass
        self._readers.clear()

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_increasing(t: np.ndarray, where: str, stamps: str, strict: bool = True) -> None:
    """Raise when ``t`` (ns) does not increase (names the first offending message)."""
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0 if strict else d < 0)
    if len(bad):
        k = int(bad[0])
        raise RosbagError(
            f"{where}: {stamps} stamps not sorted (message {k + 2} at {t[k + 1] / 1e9:.6f} s after "
            f"{t[k] / 1e9:.6f} s)"
        )


def _why(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    return text[:160]
