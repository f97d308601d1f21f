"""The paper's tables in miniature: synthetic drives with ground truth that defeat shortcuts, on a CPU.

The science instrument of the toolkit (docs/science.md). It builds the benchmark drives
(``selfodom-data synth benchmark``: train / dev / report sets by seed), one depth-pretrain and one labelling
per label source (``pipeline``: the pretrain's ``depth.ts`` through ``label_shards``; ``exact``: the true
depth through the same pass), then trains the paper's rows (:data:`RUNS`) and scores every row on the dev
and the report drives (:mod:`science_eval`) next to the shortcut baselines (constant speed at the training
median; gyro dead reckoning). Settings are chosen on **dev** only; the docs quote **report**.

Everything is resumable: the data, the pretrain, the labels and each run are skipped when done, a run
interrupted mid-stage resumes from its last checkpoint (the trainer's ``resume``), and each run's scores
are written to ``results/<run>.json`` as they come. ``--rows`` picks runs; rows not run are listed as such.

Run: ``python benchmarks/paper_tables.py [--out DIR] [--rows vio,vo,...] [--quick]`` (``--quick``: a few
minutes, tiny drives and steps, proves nothing); ``--report-only`` redraws tables and figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import science_eval as ev  # noqa: E402

SPLITS = ("dev", "report")


@dataclass(frozen=True)
class RunSpec:
    """One training run: label source, Config overrides, and where its fine stage starts.

    ``start``: another run whose coarse PoseNet this run's fine stage starts from (no coarse of its own);
    ``curve``: score dev and report every ``--eval-every`` steps through both stages."""

    name: str
    labels: str
    overrides: dict[str, Any] = field(default_factory=dict)
    start: str | None = None
    curve: bool = False
    what: str = ""


RUNS: tuple[RunSpec, ...] = (  # in the order they are run (the most informative first)
    RunSpec("vio", "pipeline", curve=True, what="SelfOdom VIO (Ours3), the user's pipeline labels"),
    RunSpec("vo", "pipeline", {"use_imu": False}, what="SelfOdom VO (no IMU)"),
    RunSpec("vio_exact", "exact", curve=True, what="VIO with exact labels (true depth)"),
    RunSpec("ours1", "pipeline", {"fine_depth_source": "pseudo"}, start="vio", what="Ours1: fine on labels"),
    RunSpec(
        "vio_no_depth_init",
        "pipeline",
        {"fine_depth_init": "paper"},
        start="vio",
        what="VIO fine without fine_depth_init=labels (the ε table's comparable row)",
    ),
    RunSpec("vo_exact", "exact", {"use_imu": False}, what="VO with exact labels"),
    RunSpec("paper_recipe", "pipeline", {"paper_recipe": True}, what="VIO with paper_recipe=true"),
    RunSpec("no_attention", "pipeline", {"attention": False}, what="VIO without attention"),
    RunSpec("no_lstm", "pipeline", {"lstm": False}, what="VIO without the pose LSTM"),
    RunSpec("window5", "pipeline", {"window": 5}, what="VIO with 5-frame windows"),
)
RUN_BY_NAME = {r.name: r for r in RUNS}


@dataclass
class Budget:
    """Steps per stage (optimiser steps of ``batch`` windows) and the evaluation cadence."""

    pretrain: int = 2000
    coarse: int = 6000  # 24k windows: about the paper's shortest coarse stage (30 epochs of 1000 windows)
    fine: int = 1500
    eval_every: int = 250
    batch: int = 4


QUICK = Budget(pretrain=16, coarse=16, fine=16, eval_every=8, batch=2)


# ------------------------------------------------------------------------------------------- stages
def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def make_data(out: Path, quick: bool) -> tuple[Path, Path]:
    """The benchmark drives (raw) and their base shards (208x64, every set); returns (raw, shards)."""
    from selfodom_data.datasets.kitti.build import build_kitti
    from selfodom_data.manifest import load_manifest
    from selfodom_data.synth.benchmark import write_benchmark

    raw, shards = out / "raw", out / "shards_base"
    if not (raw / "benchmark.json").exists():
        log("writing the benchmark drives")
        write_benchmark(raw, quick=quick)
    if not (shards / "index.json").exists():
        log("building the base shards")
        info = json.loads((raw / "benchmark.json").read_text())
        build_kitti(
            raw,
            shards,
            drives=sorted(info["drives"]),
            width=208,
            height=64,
            progress=False,
            summary=False,
            manifest=load_manifest(raw / "benchmark_manifest.yaml"),
        )
    return raw, shards


#: The pose LSTM's hidden size of the rows (the paper: 1024). On 2 CPU cores the 2x1024 bidirectional LSTM
#: and its Adam state cost 0.55 s of a 1.23 s coarse step (0.68 s at 128, measured): the rows use 128; the
#: pretrain (the pipeline's label model and Ours2) was trained at the paper's 1024.
POSE_HIDDEN = 128
PRETRAIN_POSE_HIDDEN = 1024


def common_config(budget: Budget) -> dict[str, Any]:
    return dict(
        window=3,
        pose_hidden=POSE_HIDDEN,
        batch_size=budget.batch,
        epoch_size=budget.batch * budget.eval_every,  # one epoch = one evaluation interval
        workers=0,
        height=64,
        width=208,
        progress=False,
        tensorboard=False,
        export=True,
        threads=2,
        seed=0,
        val_fraction=0.05,
        log_every=25,
        imagenet_weights="none",
    )


def train_stage(
    cfg: Any, steps: int, budget: Budget, curve_file: Path | None, shards: Path, tag: str
) -> float:
    """Train ``cfg.stage`` for ``steps`` steps (resuming a half-done run); with ``curve_file``, score the
    PoseNet on dev and report every ``eval_every`` steps (eval mode, restored after: training continues
    exactly) and append the scores to that JSON file. Returns the stage's wall time in this call."""
    from selfodom_model.training import Trainer

    key = f"epochs_{cfg.stage.replace('-', '_')}"
    cfg = dataclasses.replace(cfg, **{key: max(1, steps // budget.eval_every)})
    run = Path(cfg.out)
    cfg.resume = (run / "checkpoints" / "last.pt").is_file()
    trainer = Trainer(cfg.validate())
    if curve_file is not None:
        curve: list[dict] = json.loads(curve_file.read_text()) if curve_file.exists() else []
        done = {c["step"] for c in curve if c["stage"] == cfg.stage}

        def on_step(step: int) -> None:
            if step % budget.eval_every == 0 and step not in done:
                rec = {"run": tag, "stage": cfg.stage, "step": step}
                for split in SPLITS:
                    rec[split] = ev.score_posenet(trainer.posenet, trainer.cfg, shards, split)
                curve.append(rec)
                curve_file.parent.mkdir(parents=True, exist_ok=True)
                curve_file.write_text(json.dumps(curve))
                m = rec["report"]["motion"]
                log(f"{tag} {cfg.stage} {step}: report ratio {m['ratio_median']:.3f} corr {m['corr']:.2f}")

        trainer.on_step = on_step
    t0 = time.perf_counter()
    trainer.run()
    return time.perf_counter() - t0


def pretrain(out: Path, shards: Path, budget: Budget) -> Path:
    """depth-pretrain (VIO PoseNet + DepthNet, refine loss, no labels): the pipeline's label model and the
    paper's Ours2 (its PoseNet, scale-ambiguous, scored GT-scaled)."""
    from selfodom_model.training import Config

    run = out / "run_pretrain"
    if not (run / "export" / "depth.ts").exists():
        log("depth-pretrain")
        kw = {**common_config(budget), "pose_hidden": PRETRAIN_POSE_HIDDEN}
        cfg = Config(shards=str(shards), out=str(run), stage="depth-pretrain", **kw)
        sec = train_stage(cfg, budget.pretrain, budget, None, shards, "pretrain")
        (run / "time.json").write_text(json.dumps({"depth-pretrain": sec}))
    return run


def labelled(out: Path, base: Path, raw: Path, source: str, pretrain_run: Path) -> Path:
    """``shards_<source>``: a copy of the base shards labelled by ``source`` (pipeline | exact)."""
    from selfodom_data.labels import label_shards
    from selfodom_data.shards import open_stores

    dst = out / f"shards_{source}"
    if (dst / ".labelled").exists():
        return dst
    log(f"labelling with the {source} source")
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(base, dst)
    if source == "pipeline":
        model = pretrain_run / "export" / "depth.ts"
    else:
        model = ev.make_lookup_model(open_stores(base), raw / "synth_truth", out / "lookup_depth.ts")
    label_shards(dst, model, overwrite=True, progress=False)
    (dst / ".labelled").write_text(str(model))
    return dst


def label_quality(shards: Path, cfg: Any) -> dict[str, Any]:
    """The labels' accuracy against LIDAR (train split) and the speed their shape implies vs the truth."""
    from selfodom_data.labels.report import report_shards
    from selfodom_model.training import WindowDataset
    from selfodom_model.training.stage_start import search_forward_speed

    acc = report_shards(shards, split="train", progress=False).splits["train"]
    ds = WindowDataset(shards, split="train", n=cfg.window, with_labels=True, size=(cfg.height, cfg.width))
    speed = search_forward_speed(ds, cfg, torch.device("cpu"))
    return {
        "absrel": acc.get("accuracy", {}).get("absrel"),
        "eps_mean": acc["eps_mean"],
        "eps_std": acc["eps_std"],
        "implied_speed": speed["t_z"],
        "true_speed": speed["gt_speed"],
        "implied_over_true": speed["implied_over_gt"],
    }


def stage_done(run: Path, stage: str, steps: int) -> bool:
    """Whether ``run``'s ``stage`` was trained for at least ``steps`` steps (a larger budget resumes it)."""
    f = run / stage / "done.json"
    return f.exists() and int(json.loads(f.read_text())["steps"]) >= steps


def run_row(
    spec: RunSpec, out: Path, shards: Path, budget: Budget, phase: str = "all"
) -> dict[str, Any] | None:
    """Train ``spec`` (coarse then fine, or fine from ``spec.start``'s coarse) and score both stages;
    ``phase="coarse"``: only its coarse stage (no scores yet; returns None)."""
    from selfodom_model.training import Config

    res_file = out / "results" / f"{spec.name}.json"
    steps = {"coarse": budget.coarse, "fine": budget.fine}
    if res_file.exists():
        done = json.loads(res_file.read_text())
        if done.get("steps") == steps:
            return done
    run = out / "runs" / spec.name
    curve_file = out / "curves" / f"{spec.name}.json" if spec.curve else None
    time_file = run / "time.json"
    times: dict[str, float] = json.loads(time_file.read_text()) if time_file.exists() else {}
    kw = {**common_config(budget), **spec.overrides}
    stages = ["fine"] if spec.start else ["coarse", "fine"]
    for stage in stages:
        if stage_done(run, stage, getattr(budget, stage)) or (phase == "coarse" and stage == "fine"):
            continue
        extra: dict[str, Any] = {}
        if spec.start:
            extra["init_from"] = str(out / "runs" / spec.start / "coarse" / "export" / "pose.ts")
        cfg = Config(shards=str(shards), out=str(run), stage=stage, **kw, **extra)
        log(f"{spec.name}: {stage}")
        sec = train_stage(cfg, getattr(budget, stage), budget, curve_file, shards, spec.name)
        times[stage] = times.get(stage, 0.0) + sec
        time_file.write_text(json.dumps(times))
        (run / stage / "done.json").write_text(json.dumps({"steps": getattr(budget, stage)}))
    if phase == "coarse":
        return None
    result: dict[str, Any] = {
        "spec": dataclasses.asdict(spec),
        "steps": steps,
        "times_s": times,
        "stages": {},
    }
    for stage in stages:
        pose = run / stage / "export" / "pose.ts"
        sc = {split: ev.score_pose_file(pose, shards, split) for split in SPLITS}
        if stage == "fine" and spec.overrides.get("fine_depth_source") != "pseudo":
            sc["depth"] = {
                split: ev.score_depth_file(run / "fine" / "export" / "depth.ts", shards, split)
                for split in SPLITS
            }
        result["stages"][stage] = sc
    res_file.parent.mkdir(parents=True, exist_ok=True)
    res_file.write_text(json.dumps(result, indent=1))
    return result


# ------------------------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/selfodom_paper_tables"))
    ap.add_argument("--rows", default=",".join(r.name for r in RUNS), help="runs to train (comma list)")
    ap.add_argument("--quick", action="store_true", help="tiny drives and steps: plumbing only")
    ap.add_argument("--report-only", action="store_true", help="tables and figures from what is done")
    ap.add_argument(
        "--phase",
        choices=("coarse", "all"),
        default="all",
        help="coarse: every row's coarse stage first (the fine stages wait for a fine-stage choice on dev)",
    )
    ap.add_argument("--pretrain-steps", type=int)
    ap.add_argument("--coarse-steps", type=int)
    ap.add_argument("--fine-steps", type=int)
    args = ap.parse_args()
    budget = dataclasses.replace(QUICK) if args.quick else Budget()
    for k in ("pretrain", "coarse", "fine"):
        v = getattr(args, f"{k}_steps")
        if v:
            setattr(budget, k, v)
    torch.set_num_threads(2)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    unknown = [r for r in rows if r not in RUN_BY_NAME]
    if unknown:
        sys.exit(f"unknown rows {unknown}; choose from {', '.join(RUN_BY_NAME)}")
    (out / "budget.json").write_text(json.dumps(dataclasses.asdict(budget)))
    if not args.report_only:
        collect(out, rows, budget, args.quick, args.phase)
    import science_report

    science_report.write_report(out, [r.name for r in RUNS])


def collect(out: Path, rows: list[str], budget: Budget, quick: bool, phase: str = "all") -> None:
    from selfodom_model.training import Config

    t0 = time.perf_counter()
    raw, base = make_data(out, quick)
    pre = pretrain(out, base, budget)
    shards = {src: labelled(out, base, raw, src, pre) for src in ("pipeline", "exact")}
    cfg = Config(shards=str(base), **common_config(budget)).validate()
    fixed = out / "results" / "fixed.json"
    if fixed.exists():
        common = json.loads(fixed.read_text())
    else:
        log("labels, baselines and the pretrain")
        speed = ev.training_speed(base)
        common = {
            "training_speed_m_per_frame": speed,
            "labels": {src: label_quality(s, cfg) for src, s in shards.items()},
            "baselines": {split: ev.score_baselines(base, split, speed) for split in SPLITS},
            "pretrain": {
                "pose": {
                    split: ev.score_pose_file(pre / "export" / "pose.ts", base, split) for split in SPLITS
                },
                "depth": {
                    split: ev.score_depth_file(pre / "export" / "depth.ts", base, split) for split in SPLITS
                },
            },
            "data_s": time.perf_counter() - t0,
        }
        t = pre / "time.json"
        if t.exists():
            common["pretrain_s"] = json.loads(t.read_text())["depth-pretrain"]
        fixed.parent.mkdir(parents=True, exist_ok=True)
        fixed.write_text(json.dumps(common, indent=1))
    order = [r for r in RUNS if r.name in rows]
    for spec in order:
        if (
            spec.start
            and spec.start not in rows
            and not (out / "runs" / spec.start / "coarse" / "export").exists()
        ):
            log(f"{spec.name}: needs {spec.start}'s coarse stage: not run")
            continue
        if phase == "coarse" and spec.start:
            continue
        run_row(spec, out, shards[spec.labels], budget, phase)


if __name__ == "__main__":
    main()
