duration_s: 60.0
formation:
- shape:
    line_abreast:
      spacing_m: 0.92
  t_s: 0
name: generated
reference:
  segments:
  - line:
      duration_s: 19.8
      speed_mps: 0.34
  - circle:
      direction: cw
      radius_m: 1.5
      speed_mps: 0.34
      turns: 0.22
  - circle:
      direction: ccw
      radius_m: 6.39
      speed_mps: 0.34
      turns: 0.5
  start:
    heading_deg: 80.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.01
    y_m: 0.0
    yaw_deg: 178.0
- name: r2
  start:
    x_m: -0.321
    y_m: -1.753
    yaw_deg: -78.0
- name: r3
  start:
    x_m: -0.672
    y_m: -1.484
    yaw_deg: 2.0
- name: r4
  start:
    x_m: -2.697
    y_m: -1.986
    yaw_deg: 0.0
