duration_s: 60.0
formation:
- shape:
    column:
      spacing_m: 1.03
  t_s: 0
- blend_s: 3.9
  shape:
    wedge:
      opening_deg: 41.0
      spacing_m: 1.5
  t_s: 19.2
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 4.0
      kind: bernoulli
      laps: 1.0
      speed_mps: 0.35
  start:
    heading_deg: -103.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 0.91
    y_m: 0.0
    yaw_deg: -0.0
- name: r2
  start:
    x_m: -0.644
    y_m: -1.058
    yaw_deg: -72.0
- name: r3
  start:
    x_m: -2.031
    y_m: 1.833
    yaw_deg: 21.0
- name: r4
  start:
    x_m: 2.285
    y_m: 3.011
    yaw_deg: -2.0
