duration_s: 36.8
formation:
- shape:
    wedge:
      opening_deg: 70.0
      spacing_m: 0.92
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 4.02
      kind: gerono
      laps: 0.5
      speed_mps: 0.37
  start:
    heading_deg: -0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -1.123
    y_m: 0.572
    yaw_deg: 0.0
- name: r2
  start:
    x_m: -2.187
    y_m: 1.531
    yaw_deg: 136.0
- name: r3
  start:
    x_m: 0.906
    y_m: -0.528
    yaw_deg: -19.0
- name: r4
  start:
    x_m: -0.897
    y_m: 1.066
    yaw_deg: -172.0
- name: r5
  start:
    x_m: -2.827
    y_m: -3.012
    yaw_deg: -0.0
- name: r6
  start:
    x_m: -2.439
    y_m: 2.353
    yaw_deg: -178.0
