# The single source of dataset facts for selfodom. Read by selfodom_data.manifest; never duplicated in code.
defaults:
  window_length: 5          # n: frames per training window
  window_stride: 1          # step between consecutive window starts (frames)
  imu_samples_per_interval: 11   # m: IMU samples per frame interval, both endpoints included

kitti:
  camera: image_02
  output_size: {width: 832, height: 256}
  # Odometry sequence -> raw drive and inclusive frame range (KITTI odometry devkit readme, "Mapping to Raw Data").
  sequences:
    "00": {drive: 2011_10_03_drive_0027, start: 0, end: 4540, split: train}
    "01": {drive: 2011_10_03_drive_0042, start: 0, end: 1100, split: train}
    "02": {drive: 2011_10_03_drive_0034, start: 0, end: 4660, split: train}
    "03": {drive: 2011_09_26_drive_0067, start: 0, end: 800, split: excluded,
           note: "raw drive not in the public raw release"}
    "04": {drive: 2011_09_30_drive_0016, start: 0, end: 270, split: train}
    "05": {drive: 2011_09_30_drive_0018, start: 0, end: 2760, split: train}
    "06": {drive: 2011_09_30_drive_0020, start: 0, end: 1100, split: train}
    "07": {drive: 2011_09_30_drive_0027, start: 0, end: 1100, split: train}
    "08": {drive: 2011_09_30_drive_0028, start: 1100, end: 5170, split: train}
    "09": {drive: 2011_09_30_drive_0033, start: 0, end: 1590, split: test}
    "10": {drive: 2011_09_30_drive_0034, start: 0, end: 1200, split: test}
  # Synthetic drives written by `selfodom-data synth kitti` (the bundled default data), drive -> split.
  synthetic_drives:
    2011_09_26_drive_9001: train
    2011_09_26_drive_9002: test
  splits:
    train: ["00", "01", "02", "04", "05", "06", "07", "08"]
    test: ["09", "10"]

mvsec:
  camera: davis/left
  output_size: {width: 346, height: 260}
  frame_rate_hz: 20
  # Filled in by the MVSEC builder issue: usable frame ranges (GT-depth frame indices) and hood rows.
  sequences:
    outdoor_day1: {scene: outdoor_day, split: train}
    outdoor_day2: {scene: outdoor_day, split: train}
    outdoor_night1: {scene: outdoor_night, split: train}
    outdoor_night2: {scene: outdoor_night, split: train}
    outdoor_night3: {scene: outdoor_night, split: test}
  splits:
    train: [outdoor_day1, outdoor_day2, outdoor_night1, outdoor_night2]
    test: [outdoor_night3]
