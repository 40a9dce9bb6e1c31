duration_s: 60.0
formation:
- shape:
    wedge:
      opening_deg: 60.0
      spacing_m: 1.06
  t_s: 0
name: generated
reference:
  segments:
  - line:
      duration_s: 18.8
      speed_mps: 0.41
  - lemniscate:
      half_width_m: 6.42
      kind: gerono
      laps: 1.0
      speed_mps: 0.41
  start:
    heading_deg: -0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.13
    y_m: 0.0
    yaw_deg: -140.0
- name: r2
  start:
    x_m: 0.812
    y_m: 0.53
    yaw_deg: 0.0
- name: r3
  start:
    x_m: 1.122
    y_m: -0.494
    yaw_deg: 0.0
- name: r4
  start:
    x_m: -2.336
    y_m: 1.06
    yaw_deg: 115.0
- name: r5
  start:
    x_m: 0.064
    y_m: -1.06
    yaw_deg: -174.0
- name: r6
  start:
    x_m: -1.054
    y_m: 1.59
    yaw_deg: 0.0
