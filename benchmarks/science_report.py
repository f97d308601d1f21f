"""Tables and figures of ``benchmarks/paper_tables.py`` from its results folder (no training).

Writes ``paper_tables.md`` (every table, the report set's numbers; dev beside where a choice was made) and
``paper_tables.json`` (everything), and the figures: ``science_curves.png`` (held-out ratio and correlation
against step through both stages), ``science_speed.png`` (predicted vs true speed per frame pair) and
``science_trajectories.png`` (the report drives: truth, VIO, VO, baselines).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

SPLIT = "report"


def _load(out: Path, names: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    fixed_f = out / "results" / "fixed.json"
    fixed = json.loads(fixed_f.read_text()) if fixed_f.exists() else {}
    runs = {}
    for n in names:
        f = out / "results" / f"{n}.json"
        if f.exists():
            runs[n] = json.loads(f.read_text())
    return fixed, runs


def _f(x: Any, d: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{d}f}"


def pose_cells(sc: dict[str, Any]) -> list[str]:
    """t_rel / r_rel, GT-scaled t_rel / r_rel, ATE, ratio (p10-p90), corr, slope, rotation error."""
    m, mo = sc["mean"], sc["motion"]
    return [
        f"{_f(m['t_rel'], 1)} / {_f(m['r_rel'], 2)}",
        f"{_f(m['t_rel_gt'], 1)} / {_f(m['r_rel_gt'], 2)}",
        _f(m["ate_se3"], 2),
        f"{_f(mo['ratio_median'], 3)} ({_f(mo['ratio_p10'])}–{_f(mo['ratio_p90'])})",
        _f(mo["corr"], 2),
        _f(mo["slope"], 2),
        _f(mo["rot_err_deg_mean"], 3),
    ]


POSE_HEADER = [
    "row",
    "labels",
    "t_rel % / r_rel °/100m",
    "GT-scaled t_rel / r_rel",
    "ATE SE(3) m",
    "ratio (p10–p90)",
    "corr",
    "slope",
    "rot err °/frame",
]


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _row(label: str, source: str, runs: dict, run: str, stage: str, split: str = SPLIT) -> list[str]:
    r = runs.get(run)
    if r is None or stage not in r["stages"]:
        return [label, source] + ["not run"] + [""] * (len(POSE_HEADER) - 3)
    return [label, source] + pose_cells(r["stages"][stage][split])


def pose_tables(fixed: dict, runs: dict, split: str = SPLIT) -> dict[str, str]:
    """Markdown tables in the paper's layout (main, modules, window, supervision, recipe)."""
    b = fixed.get("baselines", {}).get(split, {})
    base = []
    if b:
        v = fixed["training_speed_m_per_frame"]
        base = [
            [f"constant speed {v:.3f} m/frame, straight", "–"] + pose_cells(b["constant"]),
            [f"gyro dead reckoning + constant {v:.3f} m/frame", "–"] + pose_cells(b["gyro"]),
        ]
    main = [
        _row("VO coarse", "pipeline", runs, "vo", "coarse", split),
        _row("VO coarse → fine", "pipeline", runs, "vo", "fine", split),
        _row("VIO coarse", "pipeline", runs, "vio", "coarse", split),
        _row("VIO coarse → fine (Ours3)", "pipeline", runs, "vio", "fine", split),
        _row("VO coarse", "exact", runs, "vo_exact", "coarse", split),
        _row("VO coarse → fine", "exact", runs, "vo_exact", "fine", split),
        _row("VIO coarse", "exact", runs, "vio_exact", "coarse", split),
        _row("VIO coarse → fine", "exact", runs, "vio_exact", "fine", split),
        *base,
    ]
    pre = fixed.get("pretrain", {}).get("pose", {}).get(split)
    ours2 = ["Ours2: no coarse stage, learned depth only (the pretrain)", "none"] + (
        pose_cells(pre) if pre else ["not run"] + [""] * 6
    )
    return {
        "main": _table(POSE_HEADER, main),
        "modules": _table(
            POSE_HEADER,
            [
                _row("no IMU (VO)", "pipeline", runs, "vo", "fine", split),
                _row("no LSTM", "pipeline", runs, "no_lstm", "fine", split),
                _row("no attention", "pipeline", runs, "no_attention", "fine", split),
                _row("all (VIO)", "pipeline", runs, "vio", "fine", split),
            ],
        ),
        "window": _table(
            POSE_HEADER,
            [
                _row("n = 3", "pipeline", runs, "vio", "fine", split),
                _row("n = 5", "pipeline", runs, "window5", "fine", split),
            ],
        ),
        "supervision": _table(
            POSE_HEADER,
            [
                _row(
                    "Ours1: fine keeps the labels (fine_depth_source=pseudo)",
                    "pipeline",
                    runs,
                    "ours1",
                    "fine",
                    split,
                ),
                ours2,
                _row("Ours3: the method", "pipeline", runs, "vio", "fine", split),
            ],
        ),
        "recipe": _table(
            POSE_HEADER,
            [
                _row("defaults, coarse", "pipeline", runs, "vio", "coarse", split),
                _row("defaults, coarse → fine", "pipeline", runs, "vio", "fine", split),
                _row("paper_recipe=true, coarse", "pipeline", runs, "paper_recipe", "coarse", split),
                _row("paper_recipe=true, coarse → fine", "pipeline", runs, "paper_recipe", "fine", split),
            ],
        ),
    }


def depth_table(fixed: dict, runs: dict, split: str = SPLIT) -> str:
    """ε μ / σ and metric AbsRel (no median scaling) of each DepthNet on ``split``."""
    rows = []

    def add(label: str, d: dict | None) -> None:
        if d is None:
            rows.append([label, "not run", "", "", ""])
            return
        rows.append(
            [
                label,
                f"{_f(d['eps']['mu'], 3)} / {_f(d['eps']['sigma'], 3)}",
                _f(d["metric"]["abs_rel"], 3),
                _f(d["metric"]["a1"], 3),
                _f(d["median_scaled"]["abs_rel"], 3),
            ]
        )

    add("pretrain DepthNet (scale-ambiguous)", fixed.get("pretrain", {}).get("depth", {}).get(split))
    for name, label in (
        ("vio", "VIO fine DepthNet (fine_depth_init=labels, default)"),
        ("vio_no_depth_init", "VIO fine DepthNet, fine_depth_init=paper"),
        ("paper_recipe", "VIO fine DepthNet, paper_recipe=true"),
        ("vo", "VO fine DepthNet"),
        ("vio_exact", "VIO fine DepthNet, exact labels"),
    ):
        r = runs.get(name)
        add(label, r["stages"]["fine"].get("depth", {}).get(split) if r and "fine" in r["stages"] else None)
    return _table(
        ["DepthNet", "ε μ / σ", "AbsRel (metric)", "δ<1.25 (metric)", "AbsRel (median-scaled)"], rows
    )


def label_table(fixed: dict) -> str:
    rows = []
    for src, q in fixed.get("labels", {}).items():
        rows.append(
            [
                src,
                _f(q.get("absrel"), 3),
                f"{_f(q['eps_mean'], 3)} / {_f(q['eps_std'], 3)}",
                f"{_f(q['implied_speed'], 3)} / {_f(q['true_speed'], 3)}",
                _f(q["implied_over_true"], 3),
            ]
        )
    return _table(["labels", "AbsRel vs LIDAR", "ε μ / σ", "implied / true m/frame", "implied/true"], rows)


def time_table(fixed: dict, runs: dict) -> str:
    rows = [["data (synth + build)", _f(fixed.get("data_s", float("nan")) / 60, 1)]]
    if "pretrain_s" in fixed:
        rows.append(["depth-pretrain", _f(fixed["pretrain_s"] / 60, 1)])
    for n, r in runs.items():
        for st, sec in r.get("times_s", {}).items():
            rows.append([f"{n} {st}", _f(sec / 60, 1)])
    return _table(["stage", "minutes"], rows)


# ------------------------------------------------------------------------------------------- figures
def plot_curves(out: Path, names: tuple[str, ...] = ("vio", "vio_exact")) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {}
    for n in names:
        f = out / "curves" / f"{n}.json"
        if f.exists():
            curves[n] = json.loads(f.read_text())
    if not curves:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for (n, c), col in zip(curves.items(), ("C0", "C1", "C2"), strict=False):
        for split, ls in (("report", "-"), ("dev", ":")):
            s = np.array([p["step"] for p in c])
            m = [p[split]["motion"] for p in c]
            lab = f"{n} ({split})"
            axes[0].plot(s, [x["ratio_median"] for x in m], ls, color=col, marker="o", ms=3, label=lab)
            if split == "report":
                axes[0].fill_between(
                    s, [x["ratio_p10"] for x in m], [x["ratio_p90"] for x in m], color=col, alpha=0.12
                )
            axes[1].plot(s, [x["corr"] for x in m], ls, color=col, marker="o", ms=3, label=lab)
            axes[2].plot(s, [x["rot_err_deg_mean"] for x in m], ls, color=col, marker="o", ms=3, label=lab)
        coarse_end = max((p["step"] for p in c if p["stage"] == "coarse"), default=None)
        if coarse_end:
            for ax in axes:
                ax.axvline(coarse_end, color=col, lw=0.8, ls="--")
    axes[0].axhspan(0.95, 1.05, color="g", alpha=0.08)
    axes[0].axhline(1.0, color="g", lw=0.8)
    axes[0].set(ylabel="median |t_pred| / |t_true|", xlabel="step (coarse, then fine after the dashed line)")
    axes[1].set(ylabel="Pearson corr of |t|", xlabel="step")
    axes[2].set(ylabel="rotation error (deg/frame)", xlabel="step")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "science_curves.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _predictions(out: Path, runs: dict[str, str], split: str = SPLIT) -> dict[str, dict[str, Any]]:
    """``label -> sequence -> (gt, est)`` for the exported PoseNets ``runs`` (label -> pose.ts path)."""
    import science_eval as ev

    from selfodom_model.training import load_posenet

    preds = {}
    for label, path in runs.items():
        p = Path(path)
        if p.exists():
            net, cfg = load_posenet(p)
            preds[label] = ev.predict_split(net, cfg, out / "shards_base", split)
    return preds


def plot_speed_and_trajectories(out: Path, fixed: dict) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from selfodom_data.geometry import inverse_general, relative_poses
    from selfodom_data.shards import open_stores
    from selfodom_model.evaluate.motion import chain, constant_speed_poses, gyro_poses, motion_metrics

    sources = {}
    for label, run in (("VIO", "vio"), ("VO", "vo"), ("VIO exact labels", "vio_exact")):
        # the finished row (coarse -> fine) where it exists, else its coarse stage, labelled as such
        fine, coarse = (out / "runs" / run / s / "export" / "pose.ts" for s in ("fine", "coarse"))
        if fine.exists():
            sources[f"{label} (Ours3)" if run == "vio" else label] = fine
        elif coarse.exists():
            sources[f"{label} coarse"] = coarse
    preds = _predictions(out, {k: str(v) for k, v in sources.items()})
    if not preds or "training_speed_m_per_frame" not in fixed:
        return []
    speed = fixed["training_speed_m_per_frame"]
    base: dict[str, dict[str, Any]] = {"constant speed": {}, "gyro DR": {}}
    for st in open_stores(out / "shards_base", split=SPLIT):
        gt = inverse_general(st["pose"][0])[None] @ st["pose"]
        k = len(gt) - 1
        base["constant speed"][st.sequence] = (gt, chain(constant_speed_poses(k, speed)))
        base["gyro DR"][st.sequence] = (
            gt,
            chain(gyro_poses(st["imu"], st["imu_timestamp"], st["T_cam_imu"], speed)),
        )
    paths = []
    fig, axes = plt.subplots(1, len(preds) + 1, figsize=(4 * (len(preds) + 1), 3.8), sharey=True)
    for ax, (label, seqs) in zip(
        axes, list(preds.items()) + [("constant speed", base["constant speed"])], strict=False
    ):
        G = np.concatenate([relative_poses(gt) for gt, _ in seqs.values()])
        P = np.concatenate([relative_poses(e) for _, e in seqs.values()])
        g, p = (np.linalg.norm(T[:, :3, 3], axis=1) for T in (G, P))
        ax.scatter(g, p, s=3, alpha=0.4)
        lim = max(float(g.max()), float(p.max())) * 1.05
        ax.plot([0, lim], [0, lim], "g--", lw=0.8)
        c = motion_metrics(P, G).corr  # the tables' correlation: 0 for a constant, not a rounding error
        ax.set(title=f"{label} (corr {c:.2f})", xlabel="true m/frame")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("predicted m/frame")
    fig.tight_layout()
    paths.append(out / "science_speed.png")
    fig.savefig(paths[-1], dpi=80)
    plt.close(fig)

    seqs = sorted(next(iter(preds.values())).keys())
    fig, axes = plt.subplots(1, len(seqs), figsize=(6 * len(seqs), 5))
    axes = np.atleast_1d(axes)
    allp = {**preds, **base}
    for ax, seq in zip(axes, seqs, strict=False):
        gt = next(iter(preds.values()))[seq][0]
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k-", lw=2, label="truth")
        for label, d in allp.items():
            e = d[seq][1]
            ax.plot(e[:, 0, 3], e[:, 2, 3], lw=1, label=label)
        ax.set(title=f"report drive {seq}", xlabel="x (m, first camera)", ylabel="z (m)", aspect="equal")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "science_trajectories.png")
    fig.savefig(paths[-1], dpi=80)
    plt.close(fig)
    return paths


def write_report(out: Path, names: list[str]) -> Path:
    fixed, runs = _load(out, names)
    tables = pose_tables(fixed, runs)
    dev_tables = pose_tables(fixed, runs, split="dev")
    not_run = [n for n in names if n not in runs]
    md = [f"# paper_tables results ({out})", ""]
    for key, title in (
        ("main", "Pose (report set)"),
        ("modules", "Module ablation (report set)"),
        ("window", "Window length (report set)"),
        ("supervision", "Supervision (report set)"),
        ("recipe", "paper_recipe beside the defaults (report set)"),
    ):
        md += [f"## {title}", "", tables[key], ""]
    md += ["## Depth and ε (report set)", "", depth_table(fixed, runs), ""]
    md += ["## Labels (train set)", "", label_table(fixed), ""]
    md += ["## Pose (dev set: where settings are chosen)", "", dev_tables["main"], ""]
    md += ["## Time", "", time_table(fixed, runs), ""]
    md += ["Rows not run: " + (", ".join(not_run) if not_run else "none"), ""]
    figs = [plot_curves(out)] + plot_speed_and_trajectories(out, fixed)
    md += [f"![{p.stem}]({p.name})" for p in figs if p is not None]
    path = out / "paper_tables.md"
    path.write_text("\n".join(md) + "\n")
    (out / "paper_tables.json").write_text(json.dumps({"fixed": fixed, "runs": runs}, indent=1))
    print(path.read_text())
    return path
