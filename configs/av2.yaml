# IMM-MOT on Argoverse 2 sensor logs: 10 Hz frames (nuScenes key frames are 2 Hz).
# The paper's full method (configs/imm_mot_nuscenes.yaml; every key left out keeps its
# default, i.e. the paper's value), with every quantity that the tracker counts in FRAMES
# or applies PER STEP rescaled so that it means the same span of TIME at 10 Hz (k = 5
# frames per nuScenes frame). Per-detection quantities (score filters, DBSE, NMS,
# association thresholds, measurement noise R) describe one detection and are unchanged;
# the process noise is a continuous-time PSD (motion.py integrates it over dt), so it is
# already rate-independent and unchanged.
#
#  * IMM Markov matrices are per-step transition probabilities: PI_10Hz = PI_2Hz^(1/5)
#    (principal matrix root; PI_10Hz^5 reproduces the 2 Hz matrix to 7e-5), so a model
#    switch is as likely per second as in the paper (stay 0.95 per 0.5 s -> 0.98973 per 0.1 s).
#  * Count-based max_age (frames) x5: bicycle 10 -> 50 frames = 5 s, etc. (how long a lost
#    track is kept for re-association: occlusions last a time, not a number of frames).
#  * Unchanged: punish_num (an unmatched ACTIVE track is still reported for 1 frame) and the
#    count score_decay. They bridge an isolated missed detection in the OUTPUT, and detector
#    misses are per-frame events (the simulated detector draws them independently per frame);
#    x5 would report every clutter-born track for 6 frames instead of 2.
#    On the shipped log the three variants (nuScenes config, this one, this one with
#    punish_num x5) differ by < 0.02 AMOTA: one 15 s log cannot tell them apart (README).
#  * DW window 50 -> 250 frames (the same 25 s horizon). The atan damping function is
#    evaluated per frame (dw.time_scale 1, the paper's): a track seen once and then lost
#    dies after 8 unmatched frames, 0.8 s here vs 4 s at 2 Hz; a mature car track is demoted
#    after 162 frames (16 s; 13.5 s at 2 Hz) and dies after 236 (24 s; 23 s at 2 Hz).
#    dw.time_scale: 5 (f at lag / 5: a track seen for one 2 Hz frame's worth then lives 4.9 s)
#    measured AMOTA 0.705 vs 0.714 on the shipped log (pedestrian 0.715 vs 0.769, car FP 34 vs
#    48; simulated detections, seed 0): not adopted, one 15 s log cannot tell them apart.
preprocess:
  dbse:
    enabled: true
    classes:
      bicycle: {form: exp_sq, alpha: 90.0, beta: 0.2}
      bus: {form: exp_sq, alpha: 70.0, beta: 0.1}
      car: {form: power, alpha: 0.01, beta: 0.1}
      trailer: {form: power, alpha: 0.01, beta: 0.1}
      motorcycle: {form: "off"}
      pedestrian: {form: "off"}
      truck: {form: "off"}
  score_filter: {bicycle: 0.14, bus: 0.0, car: 0.16, motorcycle: 0.16, pedestrian: 0.16, trailer: 0.1, truck: 0.0}
  nms: {enabled: true, iou_threshold: 0.08, metric: iou_bev}
motion:
  mode: imm
  force_model: null
  classes:                         # model order CV, CA, CTRV, CTRA; markov rows = "from"; 5th roots of the paper's
    bicycle:
      imm:
        initial: [0.01, 0.01, 0.01, 0.97]
        markov: &markov10 [[0.98973, 0.00413, 0.00413, 0.00201], [0.00413, 0.98973, 0.00201, 0.00413],
                           [0.00413, 0.00201, 0.98973, 0.00413], [0.00201, 0.00413, 0.00413, 0.98973]]
    bus: {imm: {initial: [0.01, 0.01, 0.03, 0.95], markov: *markov10}}
    car: {imm: {initial: [0.04, 0.04, 0.12, 0.80], markov: *markov10}}
    truck: {imm: {initial: [0.04, 0.04, 0.42, 0.5], markov: *markov10}}
    motorcycle:
      imm:
        initial: [0.4, 0.4, 0.1, 0.1]
        markov: [[0.88209, 0.09609, 0.01091, 0.01091], [0.09609, 0.88209, 0.01091, 0.01091],
                 [0.01091, 0.01091, 0.95467, 0.02351], [0.01091, 0.01091, 0.02351, 0.95467]]
    pedestrian: {imm: {models: [CTRA], markov: [[1.0]], initial: [1.0]}}
    trailer: {imm: {models: [CA], markov: [[1.0]], initial: [1.0]}}
association:
  stage1:
    bicycle: {metric: giou_3d, threshold: 1.55}
    bus: {metric: giou_bev, threshold: 1.34}
    car: {metric: giou_3d, threshold: 1.31}
    motorcycle: {metric: giou_3d, threshold: 1.44}
    pedestrian: {metric: giou_3d, threshold: 1.69}
    trailer: {metric: giou_3d, threshold: 1.25}
    truck: {metric: giou_3d, threshold: 1.21}
  stage2: {enabled: true, metric: giou_bev, threshold: 1.0}
lifecycle:
  override: null
  classes:                         # frames at 10 Hz (2 Hz value x 5); confidence: max_age 6 -> 30, decay 0.2 -> 0.04 per frame
    bicycle: {kind: count, count: {max_age: 50}, dw: {window: 250}, confidence: {max_age: 30, decay: 0.04}, output: {punish_num: 1}}
    bus: {kind: dw, dw: {active: 0.4, tentative: 0.05, window: 250}, count: {max_age: 50}, confidence: {max_age: 30, decay: 0.04}, output: {punish_num: 1}}
    car: {kind: dw, dw: {active: 0.3, tentative: 0.05, window: 250}, count: {max_age: 75}, confidence: {max_age: 30, decay: 0.04}, output: {punish_num: 0}}
    motorcycle: {kind: count, count: {max_age: 100}, dw: {window: 250}, confidence: {max_age: 30, decay: 0.04}, output: {punish_num: 1}}
    pedestrian: {kind: dw, dw: {active: 0.3, tentative: 0.1, window: 250}, count: {max_age: 50}, confidence: {max_age: 30, decay: 0.04}, output: {punish_num: 0}}
    trailer: {kind: dw, dw: {active: 0.6, tentative: 0.1, window: 250}, count: {max_age: 50}, confidence: {max_age: 30, decay: 0.04}, output: {punish_num: 0}}
    truck: {kind: count, count: {max_age: 100}, dw: {window: 250}, confidence: {max_age: 30, decay: 0.04}, output: {punish_num: 1}}
output:
  post_nms: false
  post_nms_iou: 0.08
