# IMM-MOT, the paper's full method (DBSE + IMM + DW) on nuScenes / CenterPoint detections.
# Values from the paper and its official code. Every key left out
# keeps its default; `immmot track --set key=value` overrides any key.
preprocess:
  dbse:
    enabled: true
    classes:                       # s* = min(1, s f(d)); power: d^-alpha + beta, exp_sq: exp(-(d/alpha)^2) + beta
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
  mode: imm                        # imm | single (one model per class, the Poly-MOT baseline)
  force_model: null                # CV | CA | CTRV | CTRA: every class with this single model
  classes:                         # IMM model order CV, CA, CTRV, CTRA; markov rows = "from"
    bicycle: {imm: {initial: [0.01, 0.01, 0.01, 0.97]}}
    bus: {imm: {initial: [0.01, 0.01, 0.03, 0.95]}}
    car: {imm: {initial: [0.04, 0.04, 0.12, 0.80]}}
    motorcycle:
      imm:
        initial: [0.4, 0.4, 0.1, 0.1]
        markov: [[0.6, 0.3, 0.05, 0.05], [0.3, 0.6, 0.05, 0.05], [0.05, 0.05, 0.8, 0.1], [0.05, 0.05, 0.1, 0.8]]
    truck: {imm: {initial: [0.04, 0.04, 0.42, 0.5]}}
    pedestrian: {imm: {models: [CTRA], markov: [[1.0]], initial: [1.0]}}
    trailer: {imm: {models: [CA], markov: [[1.0]], initial: [1.0]}}
association:
  stage1:                          # cost = 1 - metric; a pair is feasible when cost <= threshold
    bicycle: {metric: giou_3d, threshold: 1.55}
    bus: {metric: giou_bev, threshold: 1.34}
    car: {metric: giou_3d, threshold: 1.31}
    motorcycle: {metric: giou_3d, threshold: 1.44}
    pedestrian: {metric: giou_3d, threshold: 1.69}
    trailer: {metric: giou_3d, threshold: 1.25}
    truck: {metric: giou_3d, threshold: 1.21}
  stage2: {enabled: true, metric: giou_bev, threshold: 1.0}
lifecycle:
  override: null                   # dw | count | confidence: one lifecycle for every class
  classes:
    bicycle: {kind: count, count: {max_age: 10}}
    bus: {kind: dw, dw: {active: 0.4, tentative: 0.05}}
    car: {kind: dw, dw: {active: 0.3, tentative: 0.05}}
    motorcycle: {kind: count, count: {max_age: 20}}
    pedestrian: {kind: dw, dw: {active: 0.3, tentative: 0.1}}
    trailer: {kind: dw, dw: {active: 0.6, tentative: 0.1}}
    truck: {kind: count, count: {max_age: 20}}
output:
  post_nms: false
  post_nms_iou: 0.08
