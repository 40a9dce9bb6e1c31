duration_s: 51.1
formation:
- shape:
    column:
      spacing_m: 0.75
  t_s: 0
- blend_s: 3.0
  shape:
    wedge:
      opening_deg: 55.0
      spacing_m: 0.82
  t_s: 17.3
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 3.18
      kind: bernoulli
      laps: 1.0
      speed_mps: 0.37
  start:
    heading_deg: 75.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 2.41
    y_m: 0.0
    yaw_deg: -46.0
- name: r2
  start:
    x_m: 2.256
    y_m: -0.724
    yaw_deg: 120.0
- name: r3
  start:
    x_m: -0.935
    y_m: 0.234
    yaw_deg: 77.0
