duration_s: 45
formation:
- shape:
    wedge:
      opening_deg: 80
      spacing_m: 1.0
  t_s: 0
name: wedge-lemniscate
reference:
  segments:
  - lemniscate:
      half_width_m: 5.0
      kind: gerono
      laps: 0.6
      speed_mps: 0.4
  start:
    heading_deg: 0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 0.0
    y_m: 0.0
    yaw_deg: 0
- name: r2
  start:
    x_m: -1.0
    y_m: 0.8
    yaw_deg: 0
- name: r3
  start:
    x_m: -1.0
    y_m: -0.8
    yaw_deg: 0
- name: r4
  start:
    x_m: -2.0
    y_m: 1.5
    yaw_deg: 0
- name: r5
  start:
    x_m: -2.0
    y_m: -1.5
    yaw_deg: 0
