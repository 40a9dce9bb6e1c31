duration_s: 60.0
formation:
- shape:
    wedge:
      opening_deg: 120.0
      spacing_m: 0.94
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: cw
      radius_m: 3.59
      speed_mps: 0.39
      turns: 0.287
  - lemniscate:
      half_width_m: 7.79
      kind: gerono
      laps: 1.0
      speed_mps: 0.39
  start:
    heading_deg: -19.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -1.162
    y_m: -0.205
    yaw_deg: 0.0
- name: r2
  start:
    x_m: 0.302
    y_m: 1.562
    yaw_deg: -67.0
- name: r3
  start:
    x_m: 0.061
    y_m: -0.617
    yaw_deg: -0.0
- name: r4
  start:
    x_m: 0.741
    y_m: 1.845
    yaw_deg: 0.0
- name: r5
  start:
    x_m: 0.291
    y_m: 0.151
    yaw_deg: -117.0
- name: r6
  start:
    x_m: 1.457
    y_m: 2.908
    yaw_deg: -161.0
- name: r7
  start:
    x_m: -3.417
    y_m: -1.805
    yaw_deg: 158.0
