duration_s: 39.8
formation:
- shape:
    custom:
      followers:
      - bearing_deg: 0.0
        l_m: 0.78
      - bearing_deg: 20.0
        l_m: 2.87
      - bearing_deg: 4.0
        l_m: 2.65
      - bearing_deg: -71.0
        l_m: 1.26
      - bearing_deg: -0.0
        l_m: 1.5
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 5.49
      kind: bernoulli
      laps: 0.5
      speed_mps: 0.42
  start:
    heading_deg: -0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 0.389
    y_m: -0.315
    yaw_deg: 103.0
- name: r2
  start:
    x_m: 2.5
    y_m: 0.0
    yaw_deg: 0.0
- name: r3
  start:
    x_m: 2.348
    y_m: -0.322
    yaw_deg: -106.0
- name: r4
  start:
    x_m: 3.284
    y_m: 0.185
    yaw_deg: 174.0
- name: r5
  start:
    x_m: 1.81
    y_m: -1.191
    yaw_deg: 116.0
- name: r6
  start:
    x_m: 1.041
    y_m: 0.528
    yaw_deg: 40.0
