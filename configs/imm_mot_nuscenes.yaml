# IMM-MOT, the paper's full method (DBSE + IMM + DW), on nuScenes / CenterPoint detections: every
# parameter of the tracker, with its meaning and source. "Paper": IMM-MOT (arXiv 2502.09672);
# "official": its official code (config/nusc_config.yaml, keys named below, and the files named).
# The values are those of immmot/config/defaults.py and the config dataclasses' defaults: this file
# loads to exactly the code's defaults, and names every key of it (tests/test_config.py).
# Frame counts and per-step quantities are per nuScenes key frame (2 Hz); a preset for another frame
# rate derives from this one (derive: ..., see configs/av2.yaml). `immmot track --set key=value`
# overrides any key.

preprocess:                        # immmot.stages.preprocess: DBSE -> score filter -> NMS
  dbse:                            # Distance-Based Score Enhancement: paper eq. 11-13, official pre_processing/dbse.py
    enabled: true
    distance: 3d                   # 3d (official calculate_dist_3d) | bev: sensor to box centre
    d_min: 1.0                     # m, shorter distances are raised to d_min (keeps d^-alpha finite)
    # s* = min(1, s f(d)); power: f = d^-alpha + beta; exp_sq: f = exp(-(d/alpha)^2) + beta (official);
    # exp: f = exp(-d/alpha) + beta (eq. 13 as printed); off: s* = s (alpha, beta unused)
    classes:
      bicycle: {form: exp_sq, alpha: 90.0, beta: 0.2}
      bus: {form: exp_sq, alpha: 70.0, beta: 0.1}
      car: {form: power, alpha: 0.01, beta: 0.1}
      motorcycle: {form: "off", alpha: 1.0, beta: 0.0}
      pedestrian: {form: "off", alpha: 1.0, beta: 0.0}
      trailer: {form: power, alpha: 0.01, beta: 0.1}
      truck: {form: "off", alpha: 1.0, beta: 0.0}
  # a detection is kept when its enhanced score is above its class threshold (official SF_thre)
  score_filter: {bicycle: 0.14, bus: 0.0, car: 0.16, motorcycle: 0.16, pedestrian: 0.16, trailer: 0.1, truck: 0.0}
  # greedy per-class NMS on the enhanced score: suppress when metric > iou_threshold (official NMS_thre, NMS_metric)
  nms: {enabled: true, iou_threshold: 0.08, metric: iou_bev}

motion:                            # immmot.filter: CV, CA, CTRV, CTRA on one 14-D state, mixed by an IMM
  mode: imm                        # imm | single (each class's single_model: the Poly-MOT baseline)
  force_model: null                # CV | CA | CTRV | CTRA: every class tracked with this one model
  # imm: models; markov, per-step model transition probabilities (rows = from, in models order); initial,
  #   model probabilities at birth: official motion_model.filter, M, mu (pedestrian: one CTRA filter,
  #   trailer: one CA filter). mu_floor: lower bound of every model probability (this project's).
  # single_model: official motion_model.model (CTRA stands in for the two-wheelers' bicycle model).
  # noise, the process noise (this project's; immmot/config/defaults.py gives the reasoning): continuous-
  #   time PSDs, integrated over each step's dt: white acceleration q_acc, q_acc_z (m^2/s^3, CV, CTRV),
  #   white jerk q_jerk, q_jerk_z (m^2/s^5, CA, CTRA), turn-rate walk q_omega (rad^2/s^3, CTRV, CTRA),
  #   yaw walk q_yaw (rad^2/s), size walk q_size (m^2/s); prior stds of the unmeasured states of a newborn
  #   track (and of what CV / CA / CTRV do not model): std_acc, std_acc_z (m/s^2), std_omega (rad/s), std_vz (m/s).
  # measurement, the detector noise R (this project's): stds of x, y / z / w / l / h (m), vx, vy (m/s),
  #   yaw (rad); velocity: the detector measures vx, vy (false: std_vxy is only the newborn's prior).
  # models: per-model deviations, {CV: {noise: {...}, measurement: {...}}, ...}: the model's own Q, R and P0
  #   (what is left out is the class's; sizes, q_size and velocity are the class's for every model).
  classes:
    bicycle:
      imm:
        models: &imm4 [CV, CA, CTRV, CTRA]
        markov: &markov
          - [0.95, 0.02, 0.02, 0.01]
          - [0.02, 0.95, 0.01, 0.02]
          - [0.02, 0.01, 0.95, 0.02]
          - [0.01, 0.02, 0.02, 0.95]
        initial: [0.01, 0.01, 0.01, 0.97]
        mu_floor: 0.001
      single_model: CTRA
      noise: {q_acc: 0.3, q_acc_z: 0.1, q_jerk: 0.5, q_jerk_z: 0.1, q_omega: 0.1, q_yaw: 0.02, q_size: 0.01,
              std_acc: 1.5, std_acc_z: 0.3, std_omega: 0.5, std_vz: 0.3}
      measurement: {std_xy: 0.2, std_z: 0.1, std_w: 0.1, std_l: 0.15, std_h: 0.1, std_vxy: 0.5, std_theta: 0.2,
                    velocity: true}
      models: {}
    bus:
      imm: {models: *imm4, markov: *markov, initial: [0.01, 0.01, 0.03, 0.95], mu_floor: 0.001}
      single_model: CTRA
      noise: {q_acc: 0.3, q_acc_z: 0.1, q_jerk: 0.5, q_jerk_z: 0.1, q_omega: 0.02, q_yaw: 0.005, q_size: 0.01,
              std_acc: 1.0, std_acc_z: 0.3, std_omega: 0.2, std_vz: 0.3}
      measurement: {std_xy: 0.5, std_z: 0.2, std_w: 0.2, std_l: 0.6, std_h: 0.2, std_vxy: 0.6, std_theta: 0.1,
                    velocity: true}
      models: {}
    car:
      imm: {models: *imm4, markov: *markov, initial: [0.04, 0.04, 0.12, 0.80], mu_floor: 0.001}
      single_model: CTRA
      noise: {q_acc: 0.5, q_acc_z: 0.1, q_jerk: 1.0, q_jerk_z: 0.1, q_omega: 0.05, q_yaw: 0.01, q_size: 0.01,
              std_acc: 2.0, std_acc_z: 0.3, std_omega: 0.3, std_vz: 0.3}
      measurement: {std_xy: 0.25, std_z: 0.15, std_w: 0.1, std_l: 0.25, std_h: 0.1, std_vxy: 0.4, std_theta: 0.1,
                    velocity: true}
      models: {}
    motorcycle:
      imm:
        models: *imm4
        markov:
          - [0.6, 0.3, 0.05, 0.05]
          - [0.3, 0.6, 0.05, 0.05]
          - [0.05, 0.05, 0.8, 0.1]
          - [0.05, 0.05, 0.1, 0.8]
        initial: [0.4, 0.4, 0.1, 0.1]
        mu_floor: 0.001
      single_model: CTRA
      noise: {q_acc: 0.5, q_acc_z: 0.1, q_jerk: 1.0, q_jerk_z: 0.1, q_omega: 0.05, q_yaw: 0.02, q_size: 0.01,
              std_acc: 2.0, std_acc_z: 0.3, std_omega: 0.4, std_vz: 0.3}
      measurement: {std_xy: 0.25, std_z: 0.12, std_w: 0.1, std_l: 0.2, std_h: 0.1, std_vxy: 0.6, std_theta: 0.2,
                    velocity: true}
      models: {}
    pedestrian:
      imm: {models: [CTRA], markov: [[1.0]], initial: [1.0], mu_floor: 0.001}
      single_model: CTRA
      noise: {q_acc: 0.5, q_acc_z: 0.1, q_jerk: 1.0, q_jerk_z: 0.1, q_omega: 0.5, q_yaw: 0.1, q_size: 0.01,
              std_acc: 1.0, std_acc_z: 0.3, std_omega: 1.0, std_vz: 0.3}
      measurement: {std_xy: 0.15, std_z: 0.1, std_w: 0.08, std_l: 0.08, std_h: 0.1, std_vxy: 0.35, std_theta: 0.4,
                    velocity: true}
      models: {}
    trailer:
      imm: {models: [CA], markov: [[1.0]], initial: [1.0], mu_floor: 0.001}
      single_model: CA
      noise: {q_acc: 0.3, q_acc_z: 0.1, q_jerk: 0.5, q_jerk_z: 0.1, q_omega: 0.02, q_yaw: 0.005, q_size: 0.01,
              std_acc: 1.0, std_acc_z: 0.3, std_omega: 0.2, std_vz: 0.3}
      measurement: {std_xy: 0.5, std_z: 0.25, std_w: 0.25, std_l: 0.8, std_h: 0.3, std_vxy: 0.7, std_theta: 0.12,
                    velocity: true}
      models: {}
    truck:
      imm: {models: *imm4, markov: *markov, initial: [0.04, 0.04, 0.42, 0.5], mu_floor: 0.001}
      single_model: CTRA
      noise: {q_acc: 0.3, q_acc_z: 0.1, q_jerk: 0.5, q_jerk_z: 0.1, q_omega: 0.02, q_yaw: 0.005, q_size: 0.01,
              std_acc: 1.0, std_acc_z: 0.3, std_omega: 0.2, std_vz: 0.3}
      measurement: {std_xy: 0.45, std_z: 0.2, std_w: 0.2, std_l: 0.5, std_h: 0.25, std_vxy: 0.6, std_theta: 0.1,
                    velocity: true}
      models: {}

association:                       # immmot.stages.association: two-stage Hungarian, cost = 1 - metric in [0, 2]
  # per class: a pair is feasible when cost <= threshold (official category_metrics, first_thre)
  stage1:
    bicycle: {metric: giou_3d, threshold: 1.55}
    bus: {metric: giou_bev, threshold: 1.34}
    car: {metric: giou_3d, threshold: 1.31}
    motorcycle: {metric: giou_3d, threshold: 1.44}
    pedestrian: {metric: giou_3d, threshold: 1.69}
    trailer: {metric: giou_3d, threshold: 1.25}
    truck: {metric: giou_3d, threshold: 1.21}
  # the leftovers of stage 1, one metric for all classes (official two_stage, second_metric, second_thre)
  stage2: {enabled: true, metric: giou_bev, threshold: 1.0}
  gate: 10.0                       # m, BEV centre distance beyond which pairs are not compared (speed; null = official)

lifecycle:                         # immmot.stages.lifecycle
  override: null                   # dw | count | confidence: one lifecycle for every class
  # kind: dw, the Damping Window (paper) | count (Poly-MOT) | confidence (CBMOT): official life_cycle.algorithm
  #   (its CB is the count-based one). Every class carries the parameters of every kind; its kind uses its own.
  # dw: score s(t) = sum_i w_i f((i - t) / time_scale) / sum_i f((i - t) / time_scale) over the last `window`
  #   frames, w_i = 1 when associated (paper eq. 4); f = atan_official and 50 frames: official
  #   tracking/nusc_score_manage.py (exp: f(x) = exp(x / tau)); ACTIVE when s >= active, DEAD when s < tentative
  #   (paper, section "Damping Window"; official active_thres, tentative_thres); min_hits 1: born ACTIVE
  #   (official min_hit); max_age: frames unmatched until DEAD, a safety net, off (null) as in the official code.
  # count: ACTIVE after min_hits hits (official min_hit), DEAD after max_age unmatched frames (official max_age);
  #   score_decay: the reported score of an unmatched track times score_decay per frame (official decay_rate).
  # confidence: CBMOT's defaults (Benbarka et al., IROS 2021): per-frame decay, fusion with the detection score,
  #   thresholds, max_age.
  # output: an ACTIVE track is reported while unmatched for at most punish_num frames (official punish_num);
  #   score auto: the last detection's score (official) for dw and count, the confidence for confidence.
  #   The community's KITTI output policy (AB3DMOT), off here as in the paper (this project's keys):
  #   coast_frames: a track ACTIVE at its last association is reported with its predicted box for up to
  #   that many unmatched frames; coast_score_decay: every unmatched reported box's score times
  #   coast_score_decay ** frames unmatched; report_first_frames: every track with a detection this frame
  #   is reported in the scene's first N frames; report_score: ... and whenever that detection's score is
  #   >= report_score (null: off).
  classes:
    bicycle:
      kind: count
      dw: {function: atan_official, window: 50, tau: 5.0, time_scale: 1.0, active: 0.6, tentative: 0.02,
           min_hits: 1, max_age: null}
      count: {min_hits: 1, max_age: 10, score_decay: 0.05}
      confidence: &cbmot {decay_mode: subtract, decay: 0.2, fusion: multiplication, active: 0.05, death: 0.05,
                          min_hits: 1, max_age: 6}
      output: {punish_num: 1, score: auto, coast_frames: 0, coast_score_decay: 1.0, report_first_frames: 0,
               report_score: null}
    bus:
      kind: dw
      dw: {function: atan_official, window: 50, tau: 5.0, time_scale: 1.0, active: 0.4, tentative: 0.05,
           min_hits: 1, max_age: null}
      count: {min_hits: 1, max_age: 10, score_decay: 0.3}
      confidence: *cbmot
      output: {punish_num: 1, score: auto, coast_frames: 0, coast_score_decay: 1.0, report_first_frames: 0,
               report_score: null}
    car:
      kind: dw
      dw: {function: atan_official, window: 50, tau: 5.0, time_scale: 1.0, active: 0.3, tentative: 0.05,
           min_hits: 1, max_age: null}
      count: {min_hits: 1, max_age: 15, score_decay: 0.2}
      confidence: *cbmot
      output: {punish_num: 0, score: auto, coast_frames: 0, coast_score_decay: 1.0, report_first_frames: 0,
               report_score: null}
    motorcycle:
      kind: count
      dw: {function: atan_official, window: 50, tau: 5.0, time_scale: 1.0, active: 0.4, tentative: 0.02,
           min_hits: 1, max_age: null}
      count: {min_hits: 1, max_age: 20, score_decay: 0.1}
      confidence: *cbmot
      output: {punish_num: 1, score: auto, coast_frames: 0, coast_score_decay: 1.0, report_first_frames: 0,
               report_score: null}
    pedestrian:
      kind: dw
      dw: {function: atan_official, window: 50, tau: 5.0, time_scale: 1.0, active: 0.3, tentative: 0.1,
           min_hits: 1, max_age: null}
      count: {min_hits: 1, max_age: 10, score_decay: 0.15}
      confidence: *cbmot
      output: {punish_num: 0, score: auto, coast_frames: 0, coast_score_decay: 1.0, report_first_frames: 0,
               report_score: null}
    trailer:
      kind: dw
      dw: {function: atan_official, window: 50, tau: 5.0, time_scale: 1.0, active: 0.6, tentative: 0.1,
           min_hits: 1, max_age: null}
      count: {min_hits: 1, max_age: 10, score_decay: 0.15}
      confidence: *cbmot
      output: {punish_num: 0, score: auto, coast_frames: 0, coast_score_decay: 1.0, report_first_frames: 0,
               report_score: null}
    truck:
      kind: count
      dw: {function: atan_official, window: 50, tau: 5.0, time_scale: 1.0, active: 0.5, tentative: 0.08,
           min_hits: 1, max_age: null}
      count: {min_hits: 1, max_age: 20, score_decay: 0.25}
      confidence: *cbmot
      output: {punish_num: 1, score: auto, coast_frames: 0, coast_score_decay: 1.0, report_first_frames: 0,
               report_score: null}

output:                            # a last per-class NMS over the reported boxes (official post_nms: on there)
  post_nms: false
  post_nms_iou: 0.08               # suppress when BEV IoU > post_nms_iou (official output NMS_thre)

stream:                            # how far apart two consecutive frames of a scene may be (this project's)
  # s: five key-frame periods (0.5 s). A frame later than this after the previous one of its scene ends
  # every track, with a warning, and the scene starts again from it (nothing is predicted across the gap;
  # track ids keep counting). null: no limit. Seconds, so a derived preset keeps it; set it per source.
  max_gap_s: 2.5
