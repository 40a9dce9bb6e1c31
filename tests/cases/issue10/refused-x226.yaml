duration_s: 53.9
formation:
- shape:
    line_abreast:
      spacing_m: 0.7
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 7.26
      kind: bernoulli
      laps: 0.5
      speed_mps: 0.36
  start:
    heading_deg: 0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -0.49
    y_m: 0.883
    yaw_deg: 92.0
- name: r2
  start:
    x_m: 0.7
    y_m: 0.7
    yaw_deg: 32.0
- name: r3
  start:
    x_m: -0.325
    y_m: -0.114
    yaw_deg: -163.0
- name: r4
  start:
    x_m: -0.707
    y_m: 1.338
    yaw_deg: -0.0
- name: r5
  start:
    x_m: 2.0
    y_m: -1.4
    yaw_deg: 165.0
- name: r6
  start:
    x_m: 0.786
    y_m: 1.904
    yaw_deg: -68.0
- name: r7
  start:
    x_m: 0.75
    y_m: -2.1
    yaw_deg: 100.0
- name: r8
  start:
    x_m: -0.128
    y_m: 3.355
    yaw_deg: 0.0
