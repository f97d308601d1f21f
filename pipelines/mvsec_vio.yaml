# SelfOdom on MVSEC (DAVIS left, grey repeated to 3 channels), visual-inertial, night robustness.
# selfodom-train SHARDS --config pipelines/mvsec_vio.yaml --out runs/mvsec_vio  [key=value ...]
dataset: mvsec
split: train
window: 5
# height/width: unset = shard resolution (346x260); DepthNet and PoseNet accept any size
batch_size: 4
epoch_size: 1000
workers: 4
use_imu: true             # DAVIS IMU (1 kHz) resampled to m samples per 20 Hz frame interval
imu_frame: camera
attention: true
lstm: true
bidirectional: true
pose_hidden: 1024
stage: all
epochs_depth_pretrain: 100
epochs_coarse: 50         # the paper's schedule: 200 epochs of 1000 windows in all, about 50 coarse
epochs_fine: 150          # ... and the rest fine (pose about 50, depth about 90 of them in the paper)
lr_depth_pretrain: 1.0e-4
lr_coarse: 1.0e-4
# The stage starts and fine learning rates are the toolkit's defaults (docs/reproduce.md, deviations);
# left unset here so that paper_recipe=true switches them all (a key set here or on the command line
# wins over the recipe):
#   lr_fine: 1.0e-5         PoseNet in fine (the paper's)
#   lr_fine_depth: 1.0e-4   DepthNet in fine (paper: = lr_fine)
#   fine_pose_warmup: 0     fine steps with the PoseNet frozen first (the paper's)
#   coarse_t_init: search   coarse t_z bias = the speed the labels imply (paper: 0)
#   fine_depth_init: labels the fresh fine DepthNet starts at the data's median depth (paper: as built)
#   fine_max_depth: auto    2 f t: points beyond move < 0.5 px (paper: max_depth)
#   fine_scale_anchor: depth  the DepthNet's log scale held to the labels' (chosen on dev, docs/science.md;
#                           paper: none, and paper_recipe=true turns it off)
# paper_recipe: true      # the paper's values of these keys, in one switch
betas: [0.9, 0.999]
lambda_pho: 1.0
lambda_gc: 0.5
lambda_refine: 1.0
lambda_smooth: 0.1
min_depth: 0.1
max_depth: 100.0
augment: true
val_fraction: 0.05        # last 5 % of every train sequence held out: diagnostics, best.pt (paper: 0)
seed: 0
device: auto
bf16: true                # networks under bf16 autocast on CUDA; the pose LSTM and head stay float32
imagenet_weights: auto    # torchvision resnet18 ImageNet weights for both encoders (the paper)
