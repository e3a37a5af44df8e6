# IMM-MOT on KITTI tracking, class Car (PointRCNN detections, AB3DMOT's files), tracked as `car`.
# Used by `immmot track --kitti-detections ...` for the Car folder; kitti_pedestrian.yaml and
# kitti_cyclist.yaml set their own class. Keys outside the per-class sections (NMS, stage 2, gate,
# DBSE on/off, output) are shared and must be the same in the three files.
#
# What differs from nuScenes (configs/imm_mot_nuscenes.yaml, 2 Hz key frames, CenterPoint):
#  * 10 Hz: one step is 0.1 s, not 0.5 s. Every frame-counted quantity is rescaled to time.
#  * No ego poses in this layout: tracking runs in the camera frame. A parked car drifts towards
#    the camera at the ego's speed, and the whole scene swings when the ego turns, so apparent
#    accelerations are larger than an inertial frame's (process noise below).
#  * No velocity from the detector (CenterPoint measures it; PointRCNN does not): `velocity: false`,
#    so vx, vy are not measured (R_vv = +inf: they drop out of the update, the exact limit) and
#    std_vxy is only a newborn track's velocity prior (30 m/s wide, starting at 0); the velocity
#    comes from the positions (a measured zero with a wide std would still pull every velocity
#    towards 0 a little at each update; an unmeasured velocity does not).
#  * Scores are PointRCNN logits mapped by 1 / (1 + exp(-raw / 4)) (immmot.data.kitti.reader):
#    the file's floor, logit(0.3) = -0.847, maps to 0.447.
# None of these values was fitted to the shipped label file, except the output policy (the
# lifecycle's output section), which was chosen on it.
preprocess:
  dbse:
    # Off: the paper's DBSE curves were fitted to CenterPoint's score falloff on nuScenes; for
    # car the power form is ~1.06-1.08 at every range (no distance effect) and would only clip
    # the top quarter of the mapped car scores to 1, destroying their ranking.
    # `--set preprocess.dbse.enabled=true` turns the paper's curves back on.
    enabled: false
  # 0: keep every detection. The file is already cut at PointRCNN's own 0.3 (mapped 0.447); the
  # KITTI evaluation sweeps its threshold over the tracks' mean scores, so nothing is cut here.
  score_filter: {car: 0.0}
  nms: {enabled: true, iou_threshold: 0.08, metric: iou_bev}   # duplicates only: real cars never overlap in BEV
motion:
  mode: imm
  classes:
    car:
      imm: {initial: [0.04, 0.04, 0.12, 0.80]}     # the paper's car IMM (CV, CA, CTRV, CTRA)
      noise:
        # Continuous-time PSDs (SI units), so dt = 0.1 s is taken care of by the discretisation;
        # raised above the inertial-frame defaults (0.5 / 1.0 / 0.05 / 0.01) for the camera frame:
        # an ego braking at 3 m/s^2 or starting a 0.3 rad/s turn (20 m ahead: 6 m/s of apparent
        # lateral speed within ~1 s) is an apparent acceleration of several m/s^2 for every object.
        # CV stays the tightest model on straight lines (q_acc < q_jerk).
        q_acc: 2.0        # m^2/s^3: CV/CTRV velocity random walk, sqrt(q dt) = 0.45 m/s per 0.1 s step
        q_jerk: 4.0       # m^2/s^5: CA/CTRA
        q_omega: 0.1      # rad^2/s^3: the ego's turns change the apparent turn rate of everything
        q_yaw: 0.05       # rad^2/s: 0.07 rad per step of yaw jitter / ego yaw not explained by omega
      measurement:
        # PointRCNN on KITTI cars: decimetre-level centres (LiDAR-based, mostly < 50 m), yaw ~0.1 rad.
        std_xy: 0.2
        std_z: 0.1
        std_w: 0.1
        std_l: 0.2
        std_h: 0.1
        std_theta: 0.1
        std_vxy: 30.0     # prior std of a newborn's velocity (see the header)
        velocity: false   # PointRCNN gives none
association:
  stage1:
    # Kept at the paper's value (gIoU >= -0.31): at 10 Hz the prediction error is small once the
    # velocity is known, but a track's *second* frame predicts with zero velocity and an oncoming
    # car moves ~2.5 m per frame relative to the camera: IoU ~0.2 or less, so a tight threshold
    # would cut young tracks in two. Wrong pairs are kept off by the Hungarian and the 10 m gate.
    car: {metric: giou_3d, threshold: 1.31}
  stage2: {enabled: true, metric: giou_bev, threshold: 1.0}
  gate: 10.0          # m: 100 m/s of relative speed for one 0.1 s step (the gate only bounds the work)
lifecycle:
  classes:
    car:
      kind: dw
      dw:
        # Damping window with exponential weights f(x) = exp(x / tau), tau in frames. The paper's
        # atan weights are fixed per frame, so at 10 Hz they would forget 5x faster in seconds than
        # on nuScenes; exp makes the memory a time constant: tau = 10 frames = 1 s.
        # A long track missing k frames has s ~ exp(-k / tau): output stops (s < active = 0.4) after
        # 10 misses (1 s) and the track dies (s < tentative = 0.1) after 23 misses (2.3 s, enough
        # to bridge a car passing in front); a track re-found after a 1 s gap is active again at
        # its first hit (s = 0.43).
        function: exp
        tau: 10.0
        window: 50        # 5 s: exp(-50 / 10) < 0.007, nothing older matters
        active: 0.4
        tentative: 0.1
        # 3 hits (0.3 s) before a track is reported, AB3DMOT's KITTI setting: a real car persists
        # over many 0.1 s frames, single-frame clutter does not; costs the first 2 frames of a track.
        # (The paper's min_hits = 1 is for 2 Hz, where 3 hits would be 1.5 s.)
        min_hits: 3
      output:
        # The output policy, chosen on the shipped sequence 0001 with the KITTI 3D-MOT protocol
        # (sAMOTA at 3D IoU 0.25) and HOTA (benchmarks/bench_kitti_policy.py, docs/bench/kitti_policy.md).
        # No coasting: a car track in KITTI mostly ends because the car leaves the camera's view or
        # range, not behind an occluder, so a box predicted past the last detection is mostly a false
        # one; every coasting setting tried (1 to 5 frames, with or without a score decay) lowered
        # HOTA, which counts every box, and did not raise sAMOTA beyond the sequence's noise. So
        # punish_num is 0 too (it is the same coasting, without the decay).
        punish_num: 0
        coast_frames: 0
        coast_score_decay: 1.0
        # Every car with a detection is reported during the first 3 frames of a sequence (AB3DMOT's
        # rule): there every object is new, and min_hits would hide the first two frames of each.
        report_first_frames: 3
        report_score: null  # off: a high score is no evidence against clutter that persists
        score: last_det   # the mapped score of the last associated detection
output:
  post_nms: false
stream:
  max_gap_s: 0.5      # s, five 0.1 s frames: a longer gap ends every track of the sequence (shared key)
