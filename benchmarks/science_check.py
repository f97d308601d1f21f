"""Science check: metric scale through both stages on synthetic KITTI drives with known metric motion.

Two label sources, the same training:

- **pipeline**: what a user runs. ``depth-pretrain`` (self-supervised, scale-ambiguous) -> its exported
  ``depth.ts`` -> ``label_shards`` (ε = median(LIDAR)/median(D) per frame) -> ``coarse`` -> ``fine``.
- **lookup**: a TorchScript "model" that returns the true depth of its input frame (sky 100 m), through the
  same ``label_shards``: the labels' shape is exact, so what is left is the training.

Drives: ``--drives`` synthetic drives of ``--frames`` frames (``selfodom-data synth kitti`` at 2x the shard
resolution); the ``--held-out`` drives whose mean speed is nearest the median are built with split ``test``
(never seen in training; the trainer's validation is the last ``val_fraction`` of the training drives).
Every ``--eval-every`` steps the run is checkpointed and the held-out ratio |t_pred| / |t_true| of every
frame pair of the test drives is measured with the PoseNet in eval mode (training then resumes from the
checkpoint, bit-exactly). At the end: ε μ/σ of the pretrain DepthNet and of the final fine DepthNet on
the test drives (the paper's scale-factor table: 35.4 / 4.2 before, 1.138 / 0.121 after), the pseudo
labels' accuracy against LIDAR, a Markdown table and ``science_check.png`` (held-out ratio against steps,
both stages, both label sources).

Run: ``python benchmarks/science_check.py [--out /tmp/selfodom_science] [--quick]`` (the defaults take
about an hour on 2 CPU cores; ``--quick`` a few minutes and proves nothing).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

SKY_M = 100.0


# ------------------------------------------------------------------------------------------ the data
def true_depth_at(store: Any, truth_npz: Path) -> np.ndarray:
    """True camera-z depth (N,h,w) at the store's resolution from the synth truth at an integer multiple of
    it: mean over each block (consistent with the pixel-centre scaled K); blocks touching sky -> SKY_M."""
    d = np.load(truth_npz)["depth_cam2"].astype(np.float64)[store["frame_index"]]  # (N,H,W), 0 = sky
    h, w = store.attrs["height"], store.attrs["width"]
    N, H, W = d.shape
    fy, fx = H // h, W // w
    if fy * h != H or fx * w != W:
        raise ValueError(f"truth {H}x{W} is not an integer multiple of the shards' {h}x{w}")
    blocks = d.reshape(N, h, fy, w, fx)
    out = blocks.mean(axis=(2, 4))
    out[(blocks <= 0).any(axis=(2, 4))] = SKY_M
    return out.astype(np.float32)


class LookupDepth(torch.nn.Module):
    """Returns the stored true depth of the stored image nearest to the input."""

    def __init__(self, images: torch.Tensor, depths: torch.Tensor):
        super().__init__()
        # plain tensor attributes (TorchScript keeps them; class annotations would be strings here)
        self.images = images  # (N,3,h,w) in [0,1]
        self.depths = depths  # (N,1,h,w) metres

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = ((x[:, None] - self.images[None]) ** 2).flatten(2).mean(-1)  # (B,N)
        return self.depths[d.argmin(1)]


def make_lookup_model(stores: list, truth_dir: Path, path: Path) -> Path:
    imgs, deps = [], []
    for s in stores:
        im = torch.from_numpy(s["image"]).permute(0, 3, 1, 2).float() / 255.0
        imgs.append(im.expand(-1, 3, -1, -1) if im.shape[1] == 1 else im)
        deps.append(torch.from_numpy(true_depth_at(s, truth_dir / f"{s.sequence}.npz"))[:, None])
    torch.jit.script(LookupDepth(torch.cat(imgs), torch.cat(deps))).save(str(path))
    return path


def make_data(args: argparse.Namespace, out: Path) -> tuple[Path, Path, list[str]]:
    """Synthetic raw drives and base shards (train + held-out test drives); returns (raw, shards, test)."""
    from selfodom_data.datasets.kitti.build import build_kitti
    from selfodom_data.synth.kitti import drive_names, write_kitti_raw

    raw, shards = out / "raw", out / "shards_base"
    names = list(drive_names(args.drives))
    if args.reuse and (out / "drives.json").exists() and (shards / "index.json").exists():
        print(f"reusing the drives and shards in {out}", flush=True)
        return raw, shards, json.loads((out / "drives.json").read_text())["test"]
    write_kitti_raw(raw, drives=names, n_frames=args.frames, width=2 * args.width, height=2 * args.height)
    speed = {
        n: float(
            np.linalg.norm(
                np.diff(np.load(raw / "synth_truth" / f"{n}.npz")["T_world_cam2"][:, :3, 3], axis=0), axis=1
            ).mean()
        )
        for n in names
    }
    med = float(np.median(list(speed.values())))
    test = sorted(names, key=lambda n: abs(speed[n] - med))[: args.held_out]
    # a user manifest: the packaged one with these drives and their splits (synthetic 9002 is "test" there)
    import yaml

    from selfodom_data.manifest import load_manifest, packaged_manifest_path

    doc = yaml.safe_load(packaged_manifest_path().read_text())
    doc["kitti"]["drives"] = {n: {"split": "test" if n in test else "train"} for n in names}
    (out / "manifest.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    build_kitti(
        raw,
        shards,
        drives=names,
        width=args.width,
        height=args.height,
        progress=False,
        summary=False,
        manifest=load_manifest(out / "manifest.yaml"),
    )
    (out / "drives.json").write_text(json.dumps({"speed_m_per_frame": speed, "test": test}, indent=1))
    return raw, shards, test


# ---------------------------------------------------------------------------------------- measuring
@torch.no_grad()
def held_out_ratios(run: Path, shards: Path) -> dict[str, float]:
    """|t_pred| / |t_true| of every frame pair of the test drives (PoseNet of RUN's last checkpoint,
    eval mode): median, p10, p90, and the per-pair correlation of predicted with true speed."""
    from selfodom_model.training import WindowDataset, load_posenet

    net, cfg = load_posenet(run, checkpoint="last")
    ds = WindowDataset(
        shards,
        split="test",
        n=cfg.window,
        use_imu=cfg.use_imu,
        imu_frame=cfg.imu_frame,
        size=(int(cfg.height), int(cfg.width)) if cfg.height and cfg.width else None,
    )
    tp, tg = [], []
    for i in range(0, len(ds), 8):
        b = [ds[j] for j in range(i, min(i + 8, len(ds)))]
        imu = torch.stack([x["imu"] for x in b]) if cfg.use_imu else None
        tp.append(net(torch.stack([x["image"] for x in b]), imu)[..., :3].norm(dim=-1).flatten())
        tg.append(torch.stack([x["gt_rel_pose"] for x in b])[..., :3, 3].norm(dim=-1).flatten())
    p, g = torch.cat(tp).numpy(), torch.cat(tg).numpy()
    r = p / g
    q10, q50, q90 = np.percentile(r, [10, 50, 90])
    return {
        "median": float(q50),
        "p10": float(q10),
        "p90": float(q90),
        "corr": float(np.corrcoef(p, g)[0, 1]),
        "pairs": int(len(r)),
    }


def eps_and_accuracy(shards: Path, model: Path | None = None, split: str = "test") -> dict[str, Any]:
    """ε μ/σ on ``split`` (stored labels, or ``model`` run without writing) and the labels' accuracy
    against LIDAR there (``selfodom-data report``'s numbers)."""
    from selfodom_data.labels.report import report_shards

    s = report_shards(shards, split=split, depth_model=model, progress=False).splits[split]
    return {"eps_mean": s["eps_mean"], "eps_std": s["eps_std"], "accuracy": s.get("accuracy", {})}


def label(shards_base: Path, dst: Path, model: Path) -> Path:
    import shutil

    from selfodom_data.labels import label_shards

    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(shards_base, dst)
    label_shards(dst, model, overwrite=True, progress=False)
    return dst


def run_stage(cfg: Any, shards: Path, steps: int, every: int, curve: list[dict] | None, tag: str) -> float:
    """Train ``cfg.stage`` for ``steps`` steps in chunks of ``every`` (one epoch each), measuring the
    held-out ratio after each chunk (resume continues bit-exactly); returns the wall time."""
    import dataclasses

    from selfodom_model.training import train

    t0 = time.perf_counter()
    epochs = max(1, steps // every)
    key = f"epochs_{cfg.stage.replace('-', '_')}"
    if curve is None:  # no curve: one run
        train(dataclasses.replace(cfg, **{key: epochs}))
        return time.perf_counter() - t0
    for e in range(1, epochs + 1):
        res = train(dataclasses.replace(cfg, **{key: e}, resume=e > 1))
        curve.append(
            {"run": tag, "stage": cfg.stage, "step": res.steps, **held_out_ratios(Path(cfg.out), shards)}
        )
        print(json.dumps(curve[-1]), flush=True)
    return time.perf_counter() - t0


# ------------------------------------------------------------------------------------------- report
def plot(curve: list[dict], path: Path, coarse_steps: dict[str, int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    for tag, colour in (("pipeline", "C0"), ("lookup", "C1")):
        pts = [c for c in curve if c["run"] == tag]
        if not pts:
            continue
        # fine counts its own steps: draw it after the coarse stage
        s = np.array([c["step"] + (coarse_steps.get(tag, 0) if c["stage"] == "fine" else 0) for c in pts])
        m = np.array([c["median"] for c in pts])
        ax.fill_between(s, [c["p10"] for c in pts], [c["p90"] for c in pts], color=colour, alpha=0.15)
        ax.plot(s, m, "-o", color=colour, ms=3, label=f"{tag} labels (median, p10-p90)")
        if tag in coarse_steps:
            ax.axvline(coarse_steps[tag], color=colour, ls=":", lw=1)
    ax.axhline(1.0, color="g", ls="--", lw=1)
    ax.axhspan(0.95, 1.05, color="g", alpha=0.07)
    ax.set(
        xlabel="optimiser steps (coarse, then fine after the dotted line)",
        ylabel="held-out |t_pred| / |t_true|",
        title="Metric scale on the held-out drives",
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/selfodom_science"))
    ap.add_argument("--drives", type=int, default=8)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--held-out", type=int, default=2)
    ap.add_argument("--width", type=int, default=208)
    ap.add_argument("--height", type=int, default=64)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--pretrain-steps", type=int, default=512)
    ap.add_argument("--coarse-steps", type=int, default=768)
    ap.add_argument("--fine-steps", type=int, default=512)
    ap.add_argument("--eval-every", type=int, default=64)
    ap.add_argument("--skip-lookup", action="store_true")
    ap.add_argument(
        "--reuse", action="store_true", help="keep the drives, shards and pretrain export already in --out"
    )
    ap.add_argument("--paper-recipe", action="store_true", help="the paper's starts and fine lrs")
    ap.add_argument("--plot-only", action="store_true", help="redraw the plot from --out/science_check.json")
    ap.add_argument(
        "--quick", action="store_true", help="4 drives x 24 frames, 16/32/32 steps: plumbing only"
    )
    args = ap.parse_args()
    if args.quick:
        args.drives, args.frames, args.held_out = 4, 24, 1
        args.pretrain_steps, args.coarse_steps, args.fine_steps, args.eval_every = 16, 32, 32, 16
    out = args.out
    if args.plot_only:
        doc = json.loads((out / "science_check.json").read_text())
        steps = {r["run"]: r["step"] for r in doc["curve"] if r["stage"] == "coarse"}
        plot(doc["curve"], out / "science_check.png", steps)
        print(f"wrote {out / 'science_check.png'}")
        return
    torch.set_num_threads(2)
    from selfodom_model.training import Config

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    raw, base, test = make_data(args, out)
    times: dict[str, float] = {"data": time.perf_counter() - t0}
    common = dict(
        window=3,
        batch_size=args.batch,
        epoch_size=args.batch * args.eval_every,
        workers=0,
        pose_hidden=128,
        progress=False,
        tensorboard=False,
        export=True,
        threads=2,
        seed=0,
        val_fraction=0.1,
        paper_recipe=args.paper_recipe,
        log_every=8,
    )
    # the user's pipeline: a self-supervised pretrain labels the shards
    pre = out / "run_pretrain"
    cfg = Config(shards=str(base), out=str(pre), stage="depth-pretrain", **common)
    if args.reuse and (pre / "export" / "depth.ts").exists():
        print(f"reusing the depth-pretrain export in {pre}", flush=True)
    else:
        times["pretrain"] = run_stage(cfg, base, args.pretrain_steps, args.eval_every, None, "pretrain")
    sources = {"pipeline": pre / "export" / "depth.ts"}
    if not args.skip_lookup:
        from selfodom_data.shards import open_stores

        sources["lookup"] = make_lookup_model(open_stores(base), raw / "synth_truth", out / "lookup_depth.ts")
    curve: list[dict] = []
    results: dict[str, dict[str, Any]] = {}
    coarse_steps: dict[str, int] = {}
    for tag, model in sources.items():
        shards = label(base, out / f"shards_{tag}", model)
        run = out / f"run_{tag}"
        r: dict[str, Any] = {"labels": eps_and_accuracy(shards, split="train")}  # what coarse learns from
        c = Config(shards=str(shards), out=str(run), stage="coarse", **common)
        times[f"{tag} coarse"] = run_stage(c, shards, args.coarse_steps, args.eval_every, curve, tag)
        r["coarse"] = curve[-1]
        coarse_steps[tag] = curve[-1]["step"]
        f = Config(shards=str(shards), out=str(run), stage="fine", **common)
        times[f"{tag} fine"] = run_stage(f, shards, args.fine_steps, args.eval_every, curve, tag)
        r["fine"] = curve[-1]
        r["fine_over_coarse"] = r["fine"]["median"] / r["coarse"]["median"]
        r["eps_final_depthnet"] = eps_and_accuracy(shards, run / "export" / "depth.ts")
        results[tag] = r
    results["pretrain_depthnet_eps"] = eps_and_accuracy(base, pre / "export" / "depth.ts")
    doc = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "test_drives": test,
        "results": results,
        "curve": curve,
        "times_s": times,
    }
    (out / "science_check.json").write_text(json.dumps(doc, indent=1))
    plot(curve, out / "science_check.png", coarse_steps)
    print(
        f"\nscience check: {args.drives} drives x {args.frames} frames at {args.width}x{args.height}, "
        f"held out {', '.join(test)}; pretrain {args.pretrain_steps}, coarse {args.coarse_steps}, "
        f"fine {args.fine_steps} steps of batch {args.batch}"
        + (" (paper recipe)\n" if args.paper_recipe else "\n")
    )
    print(
        "| labels | label AbsRel vs LIDAR | held-out after coarse (p10-p90) | after fine (p10-p90) "
        "| fine/coarse | corr (fine) | ε μ / σ of the final DepthNet |"
    )
    print("|---|---|---|---|---|---|---|")
    for tag in sources:
        r = results[tag]
        acc = r["labels"]["accuracy"].get("absrel", float("nan"))
        co, fi, ef = r["coarse"], r["fine"], r["eps_final_depthnet"]
        print(
            f"| {tag} | {acc:.3f} | {co['median']:.3f} ({co['p10']:.3f}-{co['p90']:.3f}) "
            f"| {fi['median']:.3f} ({fi['p10']:.3f}-{fi['p90']:.3f}) | {r['fine_over_coarse']:.3f} "
            f"| {fi['corr']:.2f} | {ef['eps_mean']:.3f} / {ef['eps_std']:.3f} |"
        )
    pe = results["pretrain_depthnet_eps"]
    print(
        f"\nε μ / σ of the pretrain DepthNet (scale-ambiguous) on the test drives: {pe['eps_mean']:.2f} / "
        f"{pe['eps_std']:.2f}"
    )
    print(", ".join(f"{k}: {v:.0f} s" for k, v in times.items()))
    print(f"wrote {out / 'science_check.json'} and {out / 'science_check.png'}")


if __name__ == "__main__":
    main()
