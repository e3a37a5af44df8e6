# Tracker noise fitted by `immmot fit` (immmot/fit/): R per class from detection residuals against the
# ground truth, Q per motion model and the IMM's transitions by one-step predictive likelihood on the
# ground-truth trajectories; everything else is the base preset's.
#
# data: synthetic world of `immmot synth --scenes 20 --seed 1011 --set train_scenes=20`
# version: v1.0-synth
# split: synth_train
# base: configs/ablation/8_full.yaml
# date: 2026-12-20
# frames: 800 in 20 scenes
# bicycle: 247 matched detections, 87 tracks, 1594 steps
# bus: 351 matched detections, 57 tracks, 801 steps
# car: 7336 matched detections, 1505 tracks, 27400 steps
# motorcycle: 326 matched detections, 116 tracks, 1725 steps
# pedestrian: 4474 matched detections, 1267 tracks, 21663 steps
# trailer: 412 matched detections, 116 tracks, 2191 steps
# truck: 1062 matched detections, 182 tracks, 2992 steps

derive: {from: ablation/8_full.yaml}
motion:
  classes:
    bicycle:
      measurement: {std_xy: 0.1421, std_z: 0.09288, std_w: 0.1042, std_l: 0.287, std_h: 0.2356, std_vxy: 0.4798,
        std_theta: 0.3905}
      models:
        CV:
          noise: {q_acc: 0.1526, q_yaw: 0.031}
        CA:
          noise: {q_jerk: 0.07872, q_yaw: 0.03106}
        CTRV:
          noise: {q_acc: 0.09237, q_omega: 0.008614, q_yaw: 0.0005497}
        CTRA:
          noise: {q_jerk: 0.05255, q_omega: 0.006895, q_yaw: 0.01584}
      imm:
        markov:
        - [0.96808, 0.01064, 0.01064, 0.01064]
        - [0.01064, 0.96808, 0.01064, 0.01064]
        - [0.01064, 0.01064, 0.96808, 0.01064]
        - [0.01064, 0.01064, 0.01064, 0.96808]
        initial: [0.1401, 0.06217, 0.09153, 0.7062]
    bus:
      measurement: {std_xy: 0.3835, std_z: 0.2321, std_w: 0.366, std_l: 1.322, std_h: 0.451, std_vxy: 0.7593, std_theta: 0.06138}
      models:
        CV:
          noise: {q_acc: 0.5157, q_yaw: 0.006946}
        CA:
          noise: {q_jerk: 0.1289, q_yaw: 0.006894}
        CTRV:
          noise: {q_acc: 0.4811, q_omega: 0.002355, q_yaw: 0.0008047}
        CTRA:
          noise: {q_jerk: 0.1145, q_omega: 0.002557, q_yaw: 0.000659}
      imm:
        markov:
        - [0.93346, 0.02218, 0.02218, 0.02218]
        - [0.02218, 0.93346, 0.02218, 0.02218]
        - [0.02218, 0.02218, 0.93346, 0.02218]
        - [0.02218, 0.02218, 0.02218, 0.93346]
        initial: [0.1401, 0.1397, 0.1022, 0.618]
    car:
      measurement: {std_xy: 0.1869, std_z: 0.1386, std_w: 0.2168, std_l: 0.5279, std_h: 0.1928, std_vxy: 0.4447,
        std_theta: 0.09147}
      models:
        CV:
          noise: {q_acc: 0.2584, q_yaw: 0.005593}
        CA:
          noise: {q_jerk: 0.1185, q_yaw: 0.005653}
        CTRV:
          noise: {q_acc: 0.2396, q_omega: 0.001319, q_yaw: 4.989e-05}
        CTRA:
          noise: {q_jerk: 0.1191, q_omega: 0.0006824, q_yaw: 0.002476}
      imm:
        markov:
        - [0.978892, 0.007036, 0.007036, 0.007036]
        - [0.007036, 0.978892, 0.007036, 0.007036]
        - [0.007036, 0.007036, 0.978892, 0.007036]
        - [0.007036, 0.007036, 0.007036, 0.978892]
        initial: [0.2628, 0.06508, 0.2904, 0.38172]
    motorcycle:
      measurement: {std_xy: 0.1542, std_z: 0.1004, std_w: 0.1072, std_l: 0.3012, std_h: 0.2172, std_vxy: 0.7126,
        std_theta: 0.2611}
      models:
        CV:
          noise: {q_acc: 0.5285, q_yaw: 0.01548}
        CA:
          noise: {q_jerk: 0.4032, q_yaw: 0.01541}
        CTRV:
          noise: {q_acc: 0.5223, q_omega: 0.0006097, q_yaw: 0.009453}
        CTRA:
          noise: {q_jerk: 0.4047, q_omega: 0.0006207, q_yaw: 0.0116}
      imm:
        markov:
        - [0.97138, 0.00954, 0.00954, 0.00954]
        - [0.00954, 0.97138, 0.00954, 0.00954]
        - [0.00954, 0.00954, 0.97138, 0.00954]
        - [0.00954, 0.00954, 0.00954, 0.97138]
        initial: [0.51751, 0.3116, 0.1021, 0.06879]
    pedestrian:
      measurement: {std_xy: 0.1548, std_z: 0.1193, std_w: 0.1221, std_l: 0.1329, std_h: 0.3171, std_vxy: 0.5151,
        std_theta: 0.6855}
      models:
        CV:
          noise: {q_acc: 0.07789, q_yaw: 0.05281}
        CA:
          noise: {q_jerk: 0.04742, q_yaw: 0.05241}
        CTRV:
          noise: {q_acc: 0.08267, q_omega: 0.009106, q_yaw: 0.1707}
        CTRA:
          noise: {q_jerk: 0.07056, q_omega: 0.01092, q_yaw: 0.2233}
    trailer:
      measurement: {std_xy: 0.4492, std_z: 0.1511, std_w: 0.4512, std_l: 1.542, std_h: 0.5591, std_vxy: 0.4967,
        std_theta: 0.1323}
      models:
        CV:
          noise: {q_acc: 0.144, q_yaw: 2.399e-05}
        CA:
          noise: {q_jerk: 0.02275, q_yaw: 2.386e-05}
        CTRV:
          noise: {q_acc: 0.1456, q_omega: 1.0e-05, q_yaw: 1.0e-05}
        CTRA:
          noise: {q_jerk: 0.0233, q_omega: 1.0e-05, q_yaw: 1.373e-05}
    truck:
      measurement: {std_xy: 0.3061, std_z: 0.1829, std_w: 0.4582, std_l: 1.167, std_h: 0.5029, std_vxy: 0.7031,
        std_theta: 0.111}
      models:
        CV:
          noise: {q_acc: 0.467, q_yaw: 0.007245}
        CA:
          noise: {q_jerk: 0.1802, q_yaw: 0.007223}
        CTRV:
          noise: {q_acc: 0.4447, q_omega: 0.000789, q_yaw: 0.001525}
        CTRA:
          noise: {q_jerk: 0.1813, q_omega: 0.0004827, q_yaw: 0.003047}
      imm:
        markov:
        - [0.9511, 0.0163, 0.0163, 0.0163]
        - [0.0163, 0.9511, 0.0163, 0.0163]
        - [0.0163, 0.0163, 0.9511, 0.0163]
        - [0.0163, 0.0163, 0.0163, 0.9511]
        initial: [0.1142, 0.1141, 0.3579, 0.4138]
