duration_s: 60.0
formation:
- shape:
    wedge:
      opening_deg: 118.0
      spacing_m: 0.97
  t_s: 0
- blend_s: 4.9
  shape:
    line_abreast:
      spacing_m: 1.21
  t_s: 22.4
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 4.21
      kind: gerono
      laps: 1.0
      speed_mps: 0.42
  start:
    heading_deg: -0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.6
    y_m: 0.0
    yaw_deg: 0.0
- name: r2
  start:
    x_m: 0.07
    y_m: 0.831
    yaw_deg: -0.0
