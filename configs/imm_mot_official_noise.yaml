# IMM-MOT with the official code's filter noise: the nuScenes preset (imm_mot_nuscenes.yaml), except
# that every motion model of every class has its own Q, R and P0 written after the official
# motion_module/motion_model.py (getProcessNoiseQ, getMeaNoiseR and the filters' initial P), translated to
# this state:
#
#   official, per filter, discrete per-step matrices on each filter's own state vector:
#     CV, CA:      P0 = 0.01 I,  Q = 100 I,  R = 0.001 I
#     CTRV, CTRA:                Q = 1 I,    R = 1 I
#
# Translation. This project's Q is continuous-time (PSDs, immmot/filter/motion.py, integrated over
# each step's dt), so each PSD is chosen to give per-step variances of the official order at the
# nuScenes key-frame step, dt = 0.5 s:
#   * white acceleration (CV, CTRV; q_acc, and q_acc_z vertically) gives var(p) = q dt^3/3 and
#     var(v) = q dt. Matched on the position: CV q dt^3/3 = 100 -> q = 300 / 0.125 = 2400
#     (var(v) = 1200 per step, the official 100 x 12); CTRV q dt^3/3 = 1 -> q = 24 (var(v) = 12).
#   * white jerk (CA, CTRA; q_jerk, q_jerk_z) gives var(p) = q dt^5/20, var(v) = q dt^3/3,
#     var(a) = q dt. Matched on the velocity, the middle one: CA q dt^3/3 = 100 -> q = 2400
#     (var(p) = 3.75, var(a) = 1200 per step); CTRA q dt^3/3 = 1 -> q = 24 (var(p) = 0.0375, var(a) = 12).
#     One PSD cannot give the same variance to position, velocity and acceleration; the same rule for
#     the two models of a kind keeps the official ratio of 100 between CV / CA and CTRV / CTRA.
#   * yaw random walk q_yaw dt = var(theta) per step: CV, CA 100 -> q_yaw = 200; CTRV, CTRA 1 -> q_yaw = 2.
#   * turn-rate random walk (CTRV, CTRA) q_omega dt = var(omega) = 1 -> q_omega = 2.
#   * R: standard deviations sqrt(0.001) = 0.0316 (CV, CA) and 1 (CTRV, CTRA) on the measured core
#     components x, y, z, vx, vy, yaw.
#   * P0 (CV, CA): a newborn's measured components start with R's variances in this project, so
#     position, velocity and yaw start at 0.001, not the official 0.01; the unmeasured vz (and CA's
#     ax, ay) get std 0.1 (variance 0.01). The official CV / CA states have no vz, az or omega, and the
#     official P0 of CTRV / CTRA is not part of this translation: those priors stay the class's.
# Not matched, and why:
#   * the sizes w, l, h: one filter per track shared by every model (immmot/filter/compact.py), so
#     their Q (q_size), R (std_w, std_l, std_h) and P0 stay the class's (the official 100 / 0.001 /
#     0.01 for CV, CA and 1 / 1 for CTRV, CTRA cannot be per model here);
#   * the velocity is measured (vx, vy, as CenterPoint gives it) in every model, and a class's
#     velocity flag is the class's; the official CTRV / CTRA carry a speed and a heading instead, so
#     their Q = 1 on the speed is compared with this state's vx, vy above;
#   * the official Q on a size or on a component its state lacks has no counterpart.
# Measured against the default preset by benchmarks/bench_official_noise.py (docs/bench/official_noise.md).

derive: {from: imm_mot_nuscenes.yaml}

motion:
  classes:
    bicycle:
      models: &official
        CV:
          noise: {q_acc: 2400.0, q_acc_z: 2400.0, q_yaw: 200.0, std_vz: 0.1}
          measurement: &r_tight {std_xy: 0.0316227766, std_z: 0.0316227766, std_vxy: 0.0316227766,
                                 std_theta: 0.0316227766}
        CA:
          noise: {q_jerk: 2400.0, q_jerk_z: 2400.0, q_yaw: 200.0, std_acc: 0.1, std_vz: 0.1}
          measurement: *r_tight
        CTRV:
          noise: {q_acc: 24.0, q_acc_z: 24.0, q_omega: 2.0, q_yaw: 2.0}
          measurement: &r_unit {std_xy: 1.0, std_z: 1.0, std_vxy: 1.0, std_theta: 1.0}
        CTRA:
          noise: {q_jerk: 24.0, q_jerk_z: 24.0, q_omega: 2.0, q_yaw: 2.0}
          measurement: *r_unit
    bus: {models: *official}
    car: {models: *official}
    motorcycle: {models: *official}
    pedestrian: {models: *official}      # one CTRA filter: its CTRA entry is used
    trailer: {models: *official}         # one CA filter: its CA entry is used
    truck: {models: *official}
