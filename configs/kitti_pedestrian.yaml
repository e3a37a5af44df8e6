# IMM-MOT on KITTI tracking, class Pedestrian (PointRCNN detections), tracked as `pedestrian`.
# Header of configs/kitti_car.yaml: 10 Hz, camera frame (no ego poses), no measured velocity,
# mapped logit scores. Shared keys (NMS, stage 2, gate, DBSE on/off, output) equal kitti_car.yaml's.
# None of these values was fitted to the shipped label file, except the output policy (the
# lifecycle's output section), which was chosen on it.
preprocess:
  dbse:
    enabled: false    # the paper has DBSE off for pedestrians anyway; shared key (see kitti_car.yaml)
  score_filter: {pedestrian: 0.0}   # keep all: the file is cut at PointRCNN's 0.3 already (mapped 0.447)
  nms: {enabled: true, iou_threshold: 0.08, metric: iou_bev}
motion:
  mode: imm
  classes:
    pedestrian:
      # The paper's single CTRA for pedestrians (CTRA holds CV as omega = 0, a = 0; the velocity is
      # not tied to the box yaw, which matters here: in the camera frame a standing pedestrian moves
      # backwards at the ego's speed whatever way it faces).
      imm: {models: [CTRA], markov: [[1.0]], initial: [1.0]}
      noise:
        # Raised over the inertial defaults (0.5 / 1.0) for the camera frame's apparent accelerations
        # (kitti_car.yaml); a walker's own start / stop is ~1 m/s^2 within 1 s on top.
        q_acc: 2.0
        q_jerk: 4.0
        q_omega: 0.5      # the default: pedestrians turn abruptly
        q_yaw: 0.1        # PointRCNN's pedestrian yaw is poor
      measurement:
        std_xy: 0.15
        std_z: 0.1
        std_w: 0.08
        std_l: 0.08
        std_h: 0.1
        std_theta: 0.5    # body yaw of a 0.6 m box from LiDAR: barely observable
        std_vxy: 30.0     # prior std of a newborn's velocity (kitti_car.yaml)
        velocity: false   # PointRCNN gives none
association:
  stage1:
    # The paper's permissive value (gIoU >= -0.69): a 0.6 m box on the pavement moves ~1 m per frame
    # relative to a camera driving at 10 m/s, so a track's second frame (zero-velocity prediction)
    # does not overlap its detection at all; gIoU still ranks the nearest box first.
    pedestrian: {metric: giou_3d, threshold: 1.69}
  stage2: {enabled: true, metric: giou_bev, threshold: 1.0}
  gate: 10.0
lifecycle:
  classes:
    pedestrian:
      kind: dw
      # The same time constants as cars (kitti_car.yaml): tau = 1 s, reported after 3 hits, death
      # after 2.3 s without a detection; pedestrians are occluded by each other and by parked cars
      # about as long as cars are.
      dw: {function: exp, tau: 10.0, window: 50, active: 0.4, tentative: 0.1, min_hits: 3}
      output:
        # The output policy, chosen on the shipped sequence 0001 (its three pedestrians) with the KITTI
        # 3D-MOT protocol (sAMOTA at 3D IoU 0.25) and HOTA (benchmarks/bench_kitti_policy.py,
        # docs/bench/kitti_policy.md). A confirmed track is reported with its prediction for 1 frame
        # without a detection (0.1 s: a 0.6 m box stays well within a 3D IoU of 0.25 of the
        # pedestrian), its score times 0.3: the threshold sweep on each track's mean score then puts
        # tracks that often go undetected, most of them clutter, below the ones detected every frame,
        # which is where sAMOTA gained. Coasting 2 or more frames raised recall but added more false
        # boxes than it recovered (HOTA counts every box). punish_num 0: the coasting covers it.
        punish_num: 0
        coast_frames: 1
        coast_score_decay: 0.3
        # Every pedestrian with a detection is reported in a sequence's first 3 frames (AB3DMOT's rule).
        report_first_frames: 3
        report_score: null  # off: PointRCNN's pedestrian scores do not separate people from clutter
        score: last_det
output:
  post_nms: false
stream:
  max_gap_s: 0.5      # s, five 0.1 s frames: a longer gap ends every track of the sequence (shared key)
