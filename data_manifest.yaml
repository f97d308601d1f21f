# The single source of dataset facts for selfodom. Read by selfodom_data.manifest; never duplicated in code.
defaults:
  window_length: 5          # n: frames per training window
  window_stride: 1          # step between consecutive window starts (frames)
  imu_samples_per_interval: 11   # m: IMU samples per frame interval, both endpoints included

kitti:
  camera: image_02
  output_size: {width: 832, height: 256}
  # Odometry sequence -> raw drive and inclusive frame range (KITTI odometry devkit readme, "Mapping to Raw Data").
  # These drives and ranges are also the split-leakage guard's reference (Manifest.split_ranges()): a store of
  # another split that uses raw frames inside a test range (e.g. `build kitti --drive 2011_09_30_drive_0033
  # --split train`, a drive of the Eigen depth split) is refused by build, label and selfodom-train.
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
  # Raw drives outside the odometry benchmark: drive -> split and optional inclusive frame range
  # ({split: train, start: 0, end: 120}; no range = every frame, also for the leakage guard). The bundled synthetic drives of `selfodom-data synth kitti`
  # are listed here; a user manifest (--manifest FILE) may list its own drives the same way.
  drives:
    2011_09_26_drive_9001: {split: train}
    2011_09_26_drive_9002: {split: test}
  splits:
    train: ["00", "01", "02", "04", "05", "06", "07", "08"]
    test: ["09", "10"]

mvsec:
  camera: davis/left
  output_size: {width: 346, height: 260}
  # Cameras (build mvsec --camera): the left DAVIS 346x260 (native size) and the left VI-Sensor 752x480
  # grey 20 Hz, stored at half size by default (376x240: about the DAVIS pixel count).
  cameras:
    davis: {output_size: {width: 346, height: 260}}
    visensor: {output_size: {width: 376, height: 240}}
  frame_rate_hz: 20         # the GT depth clock (davis/left/depth_image_rect_ts, ~20 Hz, synced to the scans)
  # Frame clock (build mvsec --clock). auto: the image clock when the camera's median image rate is below
  # auto_image_below x the depth rate (DAVIS at night: ~10.5 Hz vs 20 Hz), or for the VI-Sensor (no depth
  # images of its own); else the depth clock. Image clock: each image takes the nearest depth sample
  # within depth_tolerance_s (farther: dropped, counted); a window spans no step above
  # window_gap_periods x the median image period. A sequence with fewer windows than
  # min_window_fraction x its frames ends the build with a warning naming the cause.
  clock: {auto_image_below: 0.9, depth_tolerance_s: 0.06, window_gap_periods: 1.5, min_window_fraction: 0.1}
  # Nominal IMU rates (DAVIS MPU-6150 1 kHz, VI-Sensor ADIS16488 200 Hz); an IMU interval is invalid when a
  # gap between samples exceeds imu_max_gap_periods nominal periods (5 ms / 25 ms).
  imu_rate_hz: {davis: 1000, visensor: 200}
  imu_max_gap_periods: 5
  # Car hood: raw (distorted) DAVIS rows >= 190 (EV-FlowNet zeroes errors for rows >= 190 on outdoor
  # sequences). [start, stop) at 346x260; the builder maps it through the rectification and stores the
  # rectified, resized range as shard attr hood_rows. The hood stays in the images.
  hood_rows_raw: [190, 260]
  # Usable GT-depth frame ranges, inclusive [start, end] (0-based indices into depth_image_rect; the leakage
  # guard compares them with a store's frame_index, the recording being the raw source). Numbers:
  # FRAMES_FILTER of a public MVSEC stereo-depth loader (reference notes section 4), read as Python
  # range(start, stop) -> end = stop - 1: the loader's 'train' filter for our train sequences (it skips
  # the parked start of outdoor_day: 500 frames = 25 s), its 'test' filter for outdoor_night3.
  # Source tuples: day1 train (500, 5135), day2 train (500, 12000), night1/2 train (50, 5133) (50, 5497),
  # night3 test (25, 5429). Ranges are clamped to the frames a file has. Synthetic files (root attr
  # selfodom_synthetic) are never trimmed.
  sequences:
    outdoor_day1: {scene: outdoor_day, split: train, start: 500, end: 5134}
    outdoor_day2: {scene: outdoor_day, split: train, start: 500, end: 11999}
    outdoor_night1: {scene: outdoor_night, split: train, start: 50, end: 5132}
    outdoor_night2: {scene: outdoor_night, split: train, start: 50, end: 5496}
    outdoor_night3: {scene: outdoor_night, split: test, start: 25, end: 5428}
  splits:
    train: [outdoor_day1, outdoor_day2, outdoor_night1, outdoor_night2]
    test: [outdoor_night3]

euroc:
  # EuRoC MAV (ETH ASL, 2016): 11 sequences in the ASL folder layout (<seq>/mav0/cam0, cam1, imu0,
  # state_groundtruth_estimate0), VI-Sensor stereo 752x480 grey at 20 Hz, IMU ADIS16448 at 200 Hz, ground truth
  # (Vicon / Leica + IMU, state_groundtruth_estimate0) at 200 Hz. Stored at half size by default (376x240).
  output_size: {width: 376, height: 240}
  camera_rate_hz: 20
  imu_rate_hz: 200
  imu_max_gap_periods: 5          # an IMU interval with a gap above 5 periods (25 ms) is invalid
  window_gap_periods: 1.5         # a window spans no image step above 1.5 x the median image period
  # Split (our choice, docs/euroc.md): test = the hardest sequence of each of the three environments (fast
  # motion, motion blur, the farthest from the training motion); train = the other eight.
  sequences:
    MH_01_easy: {environment: machine_hall, split: train}
    MH_02_easy: {environment: machine_hall, split: train}
    MH_03_medium: {environment: machine_hall, split: train}
    MH_04_difficult: {environment: machine_hall, split: train}
    MH_05_difficult: {environment: machine_hall, split: test}
    V1_01_easy: {environment: vicon_room_1, split: train}
    V1_02_medium: {environment: vicon_room_1, split: train}
    V1_03_difficult: {environment: vicon_room_1, split: test}
    V2_01_easy: {environment: vicon_room_2, split: train}
    V2_02_medium: {environment: vicon_room_2, split: train}
    V2_03_difficult: {environment: vicon_room_2, split: test}

rosbag:
  # Your own recordings (ROS1 .bag, ROS2 .db3 / .mcap): the facts of a rig live in its rig file
  # (docs/own_data.md); these are the defaults a rig file may override.
  output_size: {width: 376, height: 240}
  depth_tolerance_s: 0.06         # a frame takes the nearest LIDAR scan within 60 ms (else no depth)
  window_gap_periods: 1.5         # a window spans no image step above 1.5 x the median image period
  imu_max_gap_s: 0.025            # an IMU interval with a gap above 25 ms is invalid
