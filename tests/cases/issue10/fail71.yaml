duration_s: 60.0
formation:
- shape:
    line_abreast:
      spacing_m: 1.15
  t_s: 0
name: generated
reference:
  segments:
  - line:
      duration_s: 21.7
      speed_mps: 0.13
  - lemniscate:
      half_width_m: 3.24
      kind: gerono
      laps: 0.5
      speed_mps: 0.13
  start:
    heading_deg: 27.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -0.425
    y_m: -0.654
    yaw_deg: 12.0
- name: r2
  start:
    x_m: -0.432
    y_m: 2.051
    yaw_deg: -120.0
- name: r3
  start:
    x_m: 1.262
    y_m: -1.025
    yaw_deg: 118.0
- name: r4
  start:
    x_m: -0.712
    y_m: 3.757
    yaw_deg: 129.0
