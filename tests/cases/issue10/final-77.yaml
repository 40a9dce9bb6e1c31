duration_s: 60.0
formation:
- shape:
    triangle:
      l2_m: 1.14
      l3_m: 1.53
      theta_f_deg: 80.0
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 3.23
      kind: bernoulli
      laps: 0.5
      speed_mps: 0.42
  - eight:
      laps: 0.5
      radius_m: 2.8
      speed_mps: 0.42
  start:
    heading_deg: 179.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 0.374
    y_m: 1.761
    yaw_deg: 5.0
- name: r2
  start:
    x_m: 2.07
    y_m: -0.748
    yaw_deg: 86.0
- name: r3
  start:
    x_m: 1.06
    y_m: 1.446
    yaw_deg: -0.0
