duration_s: 60.0
formation:
- shape:
    column:
      spacing_m: 0.96
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: cw
      radius_m: 1.83
      speed_mps: 0.2
      turns: 0.5
  - eight:
      laps: 0.5
      radius_m: 2.65
      speed_mps: 0.2
  start:
    heading_deg: 112.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.53
    y_m: 0.0
    yaw_deg: 2.0
- name: r2
  start:
    x_m: 1.432
    y_m: -1.177
    yaw_deg: 0.0
- name: r3
  start:
    x_m: 3.119
    y_m: -1.78
    yaw_deg: 84.0
- name: r4
  start:
    x_m: 2.187
    y_m: -0.587
    yaw_deg: 112.0
- name: r5
  start:
    x_m: 1.295
    y_m: -4.58
    yaw_deg: 97.0
- name: r6
  start:
    x_m: 1.873
    y_m: -5.879
    yaw_deg: -61.0
