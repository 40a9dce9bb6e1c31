duration_s: 60.0
formation:
- shape:
    line_abreast:
      spacing_m: 1.19
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 7.11
      kind: bernoulli
      laps: 1.0
      speed_mps: 0.33
  start:
    heading_deg: -93.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -2.202
    y_m: -0.508
    yaw_deg: -106.0
- name: r2
  start:
    x_m: 3.448
    y_m: -0.062
    yaw_deg: 1.0
- name: r3
  start:
    x_m: -0.287
    y_m: -1.565
    yaw_deg: -123.0
- name: r4
  start:
    x_m: 3.588
    y_m: 0.024
    yaw_deg: -165.0
- name: r5
  start:
    x_m: -0.547
    y_m: 0.125
    yaw_deg: 125.0
- name: r6
  start:
    x_m: 5.61
    y_m: 0.137
    yaw_deg: 128.0
- name: r7
  start:
    x_m: -3.022
    y_m: -0.09
    yaw_deg: -0.0
- name: r8
  start:
    x_m: 4.9
    y_m: -0.727
    yaw_deg: -47.0
