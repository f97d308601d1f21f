"""A long fine stage measured: does it keep the metric scale, and does it improve on coarse?

Forks every variant from the coarse PoseNet of ``paper_tables.py``'s ``vio`` row (same benchmark folder,
pipeline labels) and trains the fine stage for ``--steps`` steps, scoring the PoseNet on the dev and the
report drives every ``--eval-every`` steps (held-out ratio, t_rel, rotation error, correlation: the
``science_eval`` figures). Variants (:data:`VARIANTS`): the paper's PoseNet lr 1e-5 without and with each
scale anchor, and the previous default (lr 1e-6 after a 64-step freeze). Choices are made on **dev**; the
docs quote **report**. Resumable like ``paper_tables.py`` (each variant's run and curve).

Run: ``python benchmarks/fine_stage.py --out DIR [--variants a,b] [--steps 4000]`` after
``paper_tables.py --out DIR --rows vio --phase coarse``; ``--report-only`` redraws ``fine_stage.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import paper_tables as pt  # noqa: E402
import science_eval as ev  # noqa: E402

_PAPER_LR = {"lr_fine": 1e-5, "fine_pose_warmup": 0}
VARIANTS: dict[str, dict[str, Any]] = {
    "paper_lr": {**_PAPER_LR, "fine_scale_anchor": "none"},
    "depth_anchor": {**_PAPER_LR, "fine_scale_anchor": "depth", "fine_anchor_weight": 0.1},
    "depth_anchor_w1": {**_PAPER_LR, "fine_scale_anchor": "depth", "fine_anchor_weight": 1.0},
    "pose_anchor": {**_PAPER_LR, "fine_scale_anchor": "pose", "fine_anchor_weight": 0.1},
    "old_default": {"lr_fine": 1e-6, "fine_pose_warmup": 64, "fine_scale_anchor": "none"},
    # the paper's fine stage with the fresh DepthNet as built (no median from the labels): its final eps
    # shows the scale passing from the PoseNet to the DepthNet (the paper's eps table)
    "paper_init": {**_PAPER_LR, "fine_scale_anchor": "none", "fine_depth_init": "paper"},
}


def run_variant(name: str, out: Path, budget: pt.Budget, steps: int) -> dict[str, Any]:
    from selfodom_model.training import Config

    res_file = out / "fine_stage" / f"{name}.json"
    if res_file.exists():
        return json.loads(res_file.read_text())
    shards = out / "shards_pipeline"
    start = out / "runs" / "vio" / "coarse" / "export" / "pose.ts"
    if not start.exists():
        sys.exit(f"{start}: run paper_tables.py --out {out} --rows vio --phase coarse first")
    run = out / "fine_stage" / "runs" / name
    kw = {**pt.common_config(budget), **VARIANTS[name]}
    cfg = Config(shards=str(shards), out=str(run), stage="fine", init_from=str(start), **kw)
    pt.log(f"fine variant {name}: {steps} steps")
    curve_file = out / "fine_stage" / f"{name}.curve.json"
    if not (run / "fine" / "export" / "pose.ts").exists():
        sec = pt.train_stage(cfg, steps, budget, curve_file, shards, name)
        (run / "time.json").write_text(json.dumps({"fine": sec}))
    result = {
        "variant": name,
        "overrides": VARIANTS[name],
        "steps": steps,
        "coarse": {s: ev.score_pose_file(start, shards, s) for s in pt.SPLITS},
        "fine": {s: ev.score_pose_file(run / "fine" / "export" / "pose.ts", shards, s) for s in pt.SPLITS},
        "depth": {s: ev.score_depth_file(run / "fine" / "export" / "depth.ts", shards, s) for s in pt.SPLITS},
        "curve": json.loads(curve_file.read_text()) if curve_file.exists() else [],
        "time_s": json.loads((run / "time.json").read_text())["fine"]
        if (run / "time.json").exists()
        else None,
    }
    res_file.write_text(json.dumps(result, indent=1))
    return result


def plot(out: Path, results: dict[str, dict[str, Any]], split: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for (name, r), col in zip(results.items(), ("C0", "C1", "C2", "C3", "C4"), strict=False):
        c = r["curve"]
        if not c:
            continue
        s0 = c[0]["step"] - pt.Budget().eval_every
        steps = [p["step"] - s0 for p in c]
        co = r["coarse"][split]
        ref = co["motion"]["ratio_median"]
        axes[0].plot(
            steps, [p[split]["motion"]["ratio_median"] / ref for p in c], "-o", ms=3, color=col, label=name
        )
        axes[1].plot(steps, [p[split]["mean"]["t_rel"] for p in c], "-o", ms=3, color=col, label=name)
        axes[1].axhline(co["mean"]["t_rel"], color=col, ls=":", lw=0.8)
        axes[2].plot(
            steps, [p[split]["motion"]["rot_err_deg_mean"] for p in c], "-o", ms=3, color=col, label=name
        )
        axes[2].axhline(co["motion"]["rot_err_deg_mean"], color=col, ls=":", lw=0.8)
    axes[0].axhspan(0.97, 1.03, color="g", alpha=0.1)
    axes[0].set(xlabel="fine step", ylabel=f"{split} ratio / coarse's", title="scale kept (band: ±3 %)")
    axes[1].set(xlabel="fine step", ylabel="t_rel % (no GT scale)", title="dotted: coarse")
    axes[2].set(xlabel="fine step", ylabel="rotation error deg/frame", title="dotted: coarse")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / f"fine_stage_{split}.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def table(results: dict[str, dict[str, Any]], split: str) -> str:
    rows = [
        "| variant | ratio/coarse, worst over the run | final ratio/coarse | t_rel coarse → fine | "
        "rot err coarse → fine (°/frame) | ε μ / σ final DepthNet | AbsRel metric |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        co, fi, d = r["coarse"][split], r["fine"][split], r["depth"][split]
        ref = co["motion"]["ratio_median"]
        devs = [p[split]["motion"]["ratio_median"] / ref - 1 for p in r["curve"]] or [float("nan")]
        worst = max(devs, key=abs)
        rows.append(
            f"| {name} | {worst:+.1%} | {fi['motion']['ratio_median'] / ref - 1:+.1%} | "
            f"{co['mean']['t_rel']:.1f} → {fi['mean']['t_rel']:.1f} | "
            f"{co['motion']['rot_err_deg_mean']:.3f} → {fi['motion']['rot_err_deg_mean']:.3f} | "
            f"{d['eps']['mu']:.3f} / {d['eps']['sigma']:.3f} | {d['metric']['abs_rel']:.3f} |"
        )
    return "\n".join(rows)


def curve_table(results: dict[str, dict[str, Any]], split: str) -> str:
    """Every evaluation of the run: ratio against coarse's, t_rel and rotation error per variant."""
    names = [n for n, r in results.items() if r["curve"]]
    head = "| step | " + " | ".join(f"{n}: ratio/coarse, t_rel, rot °/frame" for n in names) + " |"
    rows = [head, "|---|" + "---|" * len(names)]
    co = {n: results[n]["coarse"][split] for n in names}
    by_step: dict[int, dict[str, Any]] = {}
    for n in names:
        for p in results[n]["curve"]:
            by_step.setdefault(int(p["step"]), {})[n] = p[split]
    for step in sorted(by_step):
        cells = []
        for n in names:
            q = by_step[step].get(n)
            if q is None:
                cells.append("")
                continue
            r = q["motion"]["ratio_median"] / co[n]["motion"]["ratio_median"] - 1
            cells.append(f"{r:+.1%}, {q['mean']['t_rel']:.1f}, {q['motion']['rot_err_deg_mean']:.3f}")
        rows.append(f"| {step} | " + " | ".join(cells) + " |")
    cells = [f"ratio {c['motion']['ratio_median']:.3f}, {c['mean']['t_rel']:.1f}, "
             f"{c['motion']['rot_err_deg_mean']:.3f}" for c in co.values()]  # fmt: skip
    rows.append("| coarse | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/selfodom_paper_tables"))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    budget = pt.Budget()
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    results = {}
    for n in names:
        f = args.out / "fine_stage" / f"{n}.json"
        if args.report_only:
            if f.exists():
                results[n] = json.loads(f.read_text())
            continue
        results[n] = run_variant(n, args.out, dataclasses.replace(budget), args.steps)
    for split in ("dev", "report"):
        print(f"\n## {split}\n\n{table(results, split)}\n\n{curve_table(results, split)}")
        print(f"![fine stage]({plot(args.out, results, split).name})")


if __name__ == "__main__":
    main()
