# IMM-MOT on KITTI tracking, class Cyclist (PointRCNN detections), tracked as `bicycle` (the nuScenes
# class whose size and motion are closest to a KITTI cyclist: bicycle plus rider).
# Header of configs/kitti_car.yaml: 10 Hz, camera frame (no ego poses), no measured velocity,
# mapped logit scores. Shared keys (NMS, stage 2, gate, DBSE on/off, output) equal kitti_car.yaml's.
# None of these values was fitted to the shipped label file (sequence 0001 has no cyclists at all);
# the output policy is kitti_pedestrian.yaml's, which was chosen on it.
preprocess:
  dbse:
    enabled: false    # shared key (kitti_car.yaml); the paper's bicycle curve was fitted to CenterPoint
  score_filter: {bicycle: 0.0}      # keep all (kitti_car.yaml)
  nms: {enabled: true, iou_threshold: 0.08, metric: iou_bev}
motion:
  mode: imm
  classes:
    bicycle:
      imm: {initial: [0.01, 0.01, 0.01, 0.97]}   # the paper's bicycle IMM
      noise:
        q_acc: 2.0        # camera-frame apparent accelerations (kitti_car.yaml)
        q_jerk: 4.0
        q_omega: 0.1
        q_yaw: 0.05
      measurement:
        std_xy: 0.2
        std_z: 0.1
        std_w: 0.1
        std_l: 0.15
        std_h: 0.1
        std_theta: 0.2
        std_vxy: 30.0     # prior std of a newborn's velocity (kitti_car.yaml)
        velocity: false   # PointRCNN gives none
association:
  stage1:
    # The paper's value: a 1.7 m x 0.6 m box moves ~1-2 m per frame relative to the camera at a
    # track's second frame (zero-velocity prediction), so it must be allowed not to overlap.
    bicycle: {metric: giou_3d, threshold: 1.55}
  stage2: {enabled: true, metric: giou_bev, threshold: 1.0}
  gate: 10.0
lifecycle:
  classes:
    bicycle:
      # DW like cars and pedestrians (the paper's count-based bicycle lifecycle was set for 2 Hz:
      # max_age 10 frames = 5 s; at 10 Hz the DW gives the same 1 s time constant as the others).
      kind: dw
      dw: {function: exp, tau: 10.0, window: 50, active: 0.4, tentative: 0.1, min_hits: 3}
      output:
        # The output policy of kitti_pedestrian.yaml (1 coasted frame, its score times 0.3; every
        # track reported in a sequence's first 3 frames; punish_num 0, covered by the coasting): the
        # shipped sequence has no cyclist to choose on, and a cyclist, like a pedestrian, is a small
        # box that PointRCNN misses now and then in mid-track; its clutter scores like a pedestrian's.
        punish_num: 0
        coast_frames: 1
        coast_score_decay: 0.3
        report_first_frames: 3
        report_score: null
        score: last_det
output:
  post_nms: false
stream:
  max_gap_s: 0.5      # s, five 0.1 s frames: a longer gap ends every track of the sequence (shared key)
