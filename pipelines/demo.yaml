# Tiny end-to-end demo on the bundled synthetic KITTI drives, a few minutes on a laptop CPU:
#   selfodom-data synth kitti data/synth && selfodom-data build kitti data/synth --out shards
#   selfodom-train shards --config pipelines/demo.yaml --stage depth-pretrain --out runs/demo_pretrain
#   selfodom-data label shards --depth-model runs/demo_pretrain/export/depth.ts
#   selfodom-train shards --config pipelines/demo.yaml --out runs/demo          # coarse -> fine
dataset: kitti
split: train
window: 3
height: 64                # resized on the fly, K scaled
width: 208
batch_size: 2
epoch_size: 16
workers: 0
use_imu: true
imu_frame: camera
attention: true
lstm: true
bidirectional: true
pose_hidden: 128          # smaller pose LSTM for speed (paper: 1024)
stage: all
epochs_depth_pretrain: 3
epochs_coarse: 3
epochs_fine: 2
lr_depth_pretrain: 1.0e-4
lr_coarse: 1.0e-4
# The stage starts and fine learning rates are the toolkit's defaults (docs/reproduce.md, deviations);
# left unset here so that paper_recipe=true switches them all (a key set here or on the command line
# wins over the recipe):
#   lr_fine: 1.0e-5         PoseNet in fine (the paper's)
#   lr_fine_depth: 1.0e-4   DepthNet in fine (paper: = lr_fine)
#   coarse_t_init: search   coarse t_z bias = the speed the labels imply (paper: 0)
#   fine_depth_init: labels the fresh fine DepthNet starts at the data's median depth (paper: as built)
#   fine_max_depth: auto    2 f t: points beyond move < 0.5 px (paper: max_depth)
#   fine_scale_anchor: depth  the DepthNet's log scale held to the labels' (chosen on dev, docs/science.md;
#                           paper: none, and paper_recipe=true turns it off)
fine_pose_warmup: 8        # fine steps with the PoseNet frozen first: shorter than this demo's 16-step
                           # fine stage (the default 64 would freeze it throughout; paper: 0)
# paper_recipe: true      # the paper's values of these keys, in one switch (fine_pose_warmup stays 8:
                           # it is set here; add fine_pose_warmup=0 for the paper's)
# fine_depth_source: pseudo  # the paper's Ours1: fine keeps the pseudo labels, PoseNet only
lambda_pho: 1.0
lambda_gc: 0.5
lambda_refine: 1.0
lambda_smooth: 0.1
augment: true
val_fraction: 0.1         # last 10 % of every train drive held out: per-epoch diagnostics, best.pt
seed: 0
device: auto
log_every: 2
