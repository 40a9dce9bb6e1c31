duration_s: 40.6
formation:
- shape:
    custom:
      followers:
      - bearing_deg: 165.0
        l_m: 2.77
      - bearing_deg: 113.0
        l_m: 1.03
      - bearing_deg: 123.0
        l_m: 2.73
      - bearing_deg: -6.0
        l_m: 1.25
      - bearing_deg: -92.0
        l_m: 0.81
      - bearing_deg: 41.0
        l_m: 2.54
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 6.03
      kind: bernoulli
      laps: 0.5
      speed_mps: 0.45
  start:
    heading_deg: -0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -1.63
    y_m: 1.748
    yaw_deg: 0.0
- name: r2
  start:
    x_m: -2.637
    y_m: 1.816
    yaw_deg: -115.0
- name: r3
  start:
    x_m: 1.313
    y_m: -0.492
    yaw_deg: -10.0
- name: r4
  start:
    x_m: -2.583
    y_m: 1.801
    yaw_deg: -0.0
- name: r5
  start:
    x_m: 0.344
    y_m: -2.15
    yaw_deg: -89.0
- name: r6
  start:
    x_m: 0.064
    y_m: -1.865
    yaw_deg: 82.0
- name: r7
  start:
    x_m: 3.514
    y_m: 1.178
    yaw_deg: 1.0
