"""Bad inputs, many of them (hypothesis): mutated KITTI calibration, OXTS and timestamp files, MVSEC HDF5
files (missing datasets, groups, wrong dtypes and shapes, NaN and unsorted stamps, non-rigid poses) and
camchain YAMLs, training configs (unknown keys, wrong types) and tampered ``zarr.json`` / ``index.json``.

Every case either parses to something sane or is refused with the reader's own error: one line that
starts with the file and names the field; never another exception (a traceback), and nothing is written.
The examples are derandomised (the same cases on every run) and counted: the end of the test output says
how many were tried (``bad-input cases tried: ...``). ``SELFODOM_HYPOTHESIS_EXAMPLES`` scales them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from bad_input_cases import CASES, ERRORS
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

EXAMPLES = int(os.environ.get("SELFODOM_HYPOTHESIS_EXAMPLES", "60"))
SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,  # the same cases every run: a failure is reproducible, CI stays stable
    database=None,  # writes nothing (no .hypothesis folder)
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
JUNK_TOKENS = ["nan", "inf", "-inf", "1e999", "", "x", "١٢", "0x1f", "--1", "1.2.3", ":", "\t", "\x00", "é"]
JUNK_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.one_of(st.floats(), st.integers(-5, 5), st.text(max_size=3)), max_size=20),
    st.lists(st.lists(st.floats(-2, 2), max_size=5), max_size=5),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=3),
)


def one_line(e: BaseException, file: Path | str, field: str) -> None:
    """The refusal names the file and (regex ``field``) what is wrong, on one line."""
    msg = str(e)
    assert "\n" not in msg, msg
    assert str(file) in msg, (msg, file)
    assert re.search(field, msg), (msg, field)


def tree(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@st.composite
def mutated(draw, text: str) -> bytes:
    """``text`` after 1-3 edits: lines dropped, doubled, swapped, inserted; tokens replaced or dropped; the
    file truncated; bytes that are not UTF-8."""
    lines = text.split("\n")
    for op in draw(st.lists(st.sampled_from(OPS), min_size=1, max_size=3)):
        i = draw(st.integers(0, max(0, len(lines) - 1)))
        if op == "drop_line" and lines:
            lines.pop(i)
        elif op == "dup_line" and lines:
            lines.insert(i, lines[i])
        elif op == "swap_lines" and len(lines) > 1:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "insert_line":
            lines.insert(i, draw(st.one_of(st.sampled_from(JUNK_TOKENS), st.text(max_size=20))))
        elif op in ("replace_token", "drop_token") and lines and lines[i].split():
            toks = lines[i].split(" ")
            k = draw(st.integers(0, len(toks) - 1))
            if op == "drop_token":
                toks.pop(k)
            else:
                toks[k] = draw(st.one_of(st.sampled_from(JUNK_TOKENS), st.text(max_size=6)))
            lines[i] = " ".join(toks)
        elif op == "truncate":
            joined = "\n".join(lines)
            lines = joined[: draw(st.integers(0, len(joined)))].split("\n")
    data = "\n".join(lines).encode("utf-8", "surrogatepass")
    if draw(st.booleans()) and draw(st.integers(0, 5)) == 0:
        k = draw(st.integers(0, len(data)))
        data = data[:k] + b"\xff\xfe" + data[k:]
    return data


OPS = ["drop_line", "dup_line", "swap_lines", "insert_line", "replace_token", "drop_token", "truncate"]


def count(target: str, refused: bool) -> None:
    CASES[target] += 1
    ERRORS[target] += int(refused)


# ---------------------------------------------------------------------------------------------- KITTI
@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """One scratch folder under pytest's tmp_path for a module's examples (hypothesis reruns a test body
    many times within one function-scoped fixture, so the cases reuse and overwrite their files)."""
    return tmp_path_factory.mktemp("bad_inputs")


@SETTINGS
@given(data=st.data())
def test_kitti_calibration_files(work, data):
    from selfodom_data.datasets.kitti.calibration import KittiInputError, load_calibration
    from selfodom_data.synth.kitti import calib_texts

    texts = calib_texts(416, 128)
    date = work / "calib" / "2011_09_26"
    date.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        (date / name).write_text(text)
    name = data.draw(st.sampled_from(sorted(texts)))
    (date / name).write_bytes(data.draw(mutated(texts[name])))
    before = tree(date)
    try:
        c = load_calibration(date)
    except KittiInputError as e:
        one_line(e, date / name, r"key '\w+'|calibration file|fx = 0")
        count("kitti calib", True)
    else:
        assert all(np.isfinite(p).all() and p.shape == (3, 4) for p in c.P_rect)
        assert np.isfinite(c.T_velo_imu).all() and np.isfinite(c.T_cam0unrect_velo).all()
        count("kitti calib", False)
    assert tree(date) == before


@SETTINGS
@given(data=st.data())
def test_kitti_oxts_files(work, data):
    from selfodom_data.datasets.kitti.reader import OxtsError, read_oxts_file
    from selfodom_data.synth.kitti import format_oxts_line

    rec = np.array([49.0, 8.4, 112.0, *np.linspace(-1, 1, 20), 0.2, 0.3, 4, 11, 2, 2, 2], dtype=np.float64)
    path = work / "oxts" / "0000000000.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.draw(mutated(format_oxts_line(rec) + "\n")))
    try:
        row = read_oxts_file(path)
    except OxtsError as e:
        one_line(e, path, r"OXTS (file|line)")
        count("kitti oxts", True)
    else:
        assert row.shape == (30,) and np.isfinite(row[:23]).all()
        count("kitti oxts", False)


@SETTINGS
@given(data=st.data())
def test_kitti_timestamps(work, data):
    from selfodom_data.datasets.kitti.reader import TimestampError, check_increasing, read_timestamps
    from selfodom_data.synth.kitti import format_timestamp

    t0 = 1317046775 * 10**9
    text = "".join(format_timestamp(t0 + k * 103_600_000) + "\n" for k in range(6))
    path = work / "ts" / "timestamps.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.draw(mutated(text)))
    try:
        t = read_timestamps(path)
        check_increasing(t, path)
    except TimestampError as e:
        one_line(e, path, r"line \d+|empty|cannot read")
        count("kitti timestamps", True)
    else:
        assert np.isfinite(t).all() and np.all(np.diff(t) > 0)
        count("kitti timestamps", False)


# ---------------------------------------------------------------------------------------------- MVSEC
STREAMS = {  # what the builder reads: name -> (the call that reads it, the documented dtype and row shape)
    "davis/left/imu": ("imu", "float64", (6,)),
    "davis/left/pose": ("poses", "float64", (4, 4)),
    "davis/left/depth_image_rect": ("timestamps", "float32", (260, 346)),
    "velodyne/scans": ("timestamps", "float32", (7, 4)),
}
DEFECTS = [
    "missing",
    "group",
    "dtype",
    "shape",
    "ts_missing",
    "ts_length",
    "nan_stamp",
    "unsorted",
    "nan_value",
]
DEFECTS += ["not_rigid", "ts_dtype", "none"]


@SETTINGS
@given(data=st.data())
def test_mvsec_hdf5_files(work, data):
    import h5py

    from selfodom_data.datasets.mvsec.reader import MvsecError, MvsecSequence

    name = data.draw(st.sampled_from(sorted(STREAMS)))
    call, dtype, row = STREAMS[name]
    defect = data.draw(st.sampled_from(DEFECTS))
    n = data.draw(st.integers(1, 6))
    folder = work / "mvsec"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    paths = {"data": folder / "s_data.hdf5", "gt": folder / "s_gt.hdf5"}
    kind = "gt" if name.startswith("davis/left/depth") or name.endswith("pose") else "data"
    values = np.zeros((n, *row), dtype=dtype)
    if name.endswith("pose"):
        values[:] = np.eye(4)
    t = 1500000000.0 + np.arange(n) * 0.05
    with h5py.File(paths["data"], "w") as fd, h5py.File(paths["gt"], "w") as fg:
        f = fd if kind == "data" else fg
        if defect == "group":
            f.create_group(name)
        elif defect != "missing":
            if defect == "dtype":
                values = values.astype(data.draw(st.sampled_from(["int16", "float16", "uint8", "complex64"])))
            if defect == "shape":
                bad = data.draw(st.lists(st.integers(0, 5), min_size=0, max_size=3))
                values = np.zeros((n, *bad), dtype=dtype)
            if defect == "nan_value":
                values.reshape(n, -1)[data.draw(st.integers(0, n - 1)), 0] = np.nan
            if defect == "not_rigid":
                values.reshape(n, -1)[data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, 15))] += 0.5
            f.create_dataset(name, data=values)
        if defect != "ts_missing":
            ts = t.copy()
            if defect == "ts_length":
                ts = ts[: data.draw(st.integers(0, max(0, n - 1)))] if n > 1 else np.concatenate([ts, ts + 1])
            if defect == "nan_stamp":
                ts[data.draw(st.integers(0, n - 1))] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
            if defect == "unsorted" and n > 1:
                i = data.draw(st.integers(1, n - 1))
                ts[i] = ts[i - 1] - data.draw(st.floats(0, 10))
            f.create_dataset(f"{name}_ts", data=ts.astype("float32" if defect == "ts_dtype" else "float64"))
    before = tree(folder)
    seq = MvsecSequence(paths["data"], paths["gt"])
    try:
        if call == "imu":
            seq.imu("davis")
        elif call == "poses":
            seq.poses("pose")
        else:
            seq.timestamps(name)
            seq.read(name, np.arange(n))
    except MvsecError as e:
        one_line(e, paths[kind], re.escape(name))
        count("mvsec hdf5", True)
    else:
        count("mvsec hdf5", False)
    finally:
        seq.close()
    assert tree(folder) == before


CALIB_KEYS = [
    "cam0.intrinsics",
    "cam0.distortion_coeffs",
    "cam0.resolution",
    "cam0.rectification_matrix",
    "cam0.projection_matrix",
    "cam0.T_cam_imu",
    "cam1.T_cn_cnm1",
    "cam2.T_cn_cnm1",
    "cam2.T_cam_imu",
    "cam2.intrinsics",
    "T_cam0_lidar",
    "cam0",
    "cam2",
]


@SETTINGS
@given(data=st.data())
def test_mvsec_calibration_yaml(work, data):
    from selfodom_data.datasets.mvsec.calibration import parse_calibration
    from selfodom_data.datasets.mvsec.reader import MvsecError
    from selfodom_data.synth.mvsec import calibration_doc

    doc = calibration_doc("outdoor_day")
    key = data.draw(st.sampled_from(CALIB_KEYS))
    parts = key.split(".")
    parent = doc
    for p in parts[:-1]:
        parent = parent[p]
    if data.draw(st.booleans()) and data.draw(st.integers(0, 3)) == 0:
        parent.pop(parts[-1])
    else:
        parent[parts[-1]] = data.draw(JUNK_VALUES)
    text = yaml.safe_dump(doc, default_flow_style=None, width=200)
    if data.draw(st.integers(0, 7)) == 0:  # stray text before the first key / broken yaml
        text = data.draw(st.sampled_from(["%%% stray\n", "[\n", "cam0: [\n", "\t: :\n"])) + text
    source = str(work / "camchain-imucam-outdoor_day.yaml")
    try:
        c = parse_calibration(text, source)
        for cam in ("cam0", "cam1", "cam2"):
            cc = c.cam(cam)
            cc.K, cc.D, cc.R_rect, cc.P_rect, cc.R_rect4  # noqa: B018 - what the builder reads
        c.T_cam0_lidar, c.T_cam0_visensor_imu()  # noqa: B018
    except MvsecError as e:
        field = "|".join(re.escape(k) for k in {key, parts[0], parts[-1]}) + "|yaml"
        one_line(e, source, field)
        count("mvsec calibration", True)
    else:
        count("mvsec calibration", False)


# ---------------------------------------------------------------------------------------------- configs
@SETTINGS
@given(data=st.data())
def test_training_configs(work, data):
    from dataclasses import fields

    from selfodom_model.training import Config, ConfigError, load_config

    names = sorted(f.name for f in fields(Config))
    doc = yaml.safe_load((Path(__file__).resolve().parent.parent / "pipelines" / "demo.yaml").read_text())
    if data.draw(st.integers(0, 4)) == 0:
        key = data.draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
    else:
        key = data.draw(st.sampled_from(names))
    doc[key] = data.draw(JUNK_VALUES)
    path = work / "cfg" / "run.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc))
    before = tree(path.parent)
    try:
        load_config(path)
    except ConfigError as e:
        one_line(e, path, re.escape(key))
        count("training config", True)
    else:
        count("training config", False)
    assert tree(path.parent) == before


# ------------------------------------------------------------------------------------- store metadata
@pytest.fixture(scope="module")
def clean_store(tmp_path_factory) -> Path:
    from synthetic_shards import make_shards

    root = tmp_path_factory.mktemp("tamper") / "sh"
    make_shards(root, {"a": "train"}, n_frames=6, height=8, width=12)
    return root


def json_paths(doc, prefix=()):
    """Every (path, value) inside a JSON document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from json_paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from json_paths(v, (*prefix, i))


@settings(SETTINGS, max_examples=max(10, EXAMPLES * 2 // 3))
@given(data=st.data())
def test_tampered_store_metadata(clean_store, work, data):
    from selfodom_data.shards import ShardError, ShardStore, open_stores, verify_shards

    root = work / "tamper"
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(clean_store, root)
    store = root / "kitti" / "a.zarr"
    files = [root / "index.json", store / "zarr.json"]
    files += [store / n / "zarr.json" for n in ("image", "pose", "timestamp", "window_start", "labels/eps")]
    target = data.draw(st.sampled_from(files))
    doc = json.loads(target.read_text())
    if data.draw(st.integers(0, 9)) == 0:
        target.write_bytes(data.draw(mutated(target.read_text())))
        field = "zarr.json|index.json"
    else:
        paths = [p for p, _ in json_paths(doc) if p]
        where = data.draw(st.sampled_from(paths))
        parent = doc
        for k in where[:-1]:
            parent = parent[k]
        if isinstance(parent, dict) and data.draw(st.booleans()):
            parent.pop(where[-1])
        else:
            parent[where[-1]] = data.draw(JUNK_VALUES)
        target.write_text(json.dumps(doc, allow_nan=True))
        field = ".*"
    before = tree(root)
    refused = False
    try:
        for st_ in open_stores(root):
            st_.window(0, 3, with_labels=True)
            st_.frames("image", 0, 6)
        ShardStore(store).window(0, 3)
    except ShardError as e:
        one_line(e, target.relative_to(root).as_posix().split("/")[-1], field)
        assert str(root) in str(e)
        refused = True
    res = verify_shards(root)  # never raises on a bad store: it reports
    if refused:
        assert not res.clean, (target, res)
    assert tree(root) == before
    count("store metadata", refused)
