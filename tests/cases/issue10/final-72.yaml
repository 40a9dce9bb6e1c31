duration_s: 38.4
formation:
- shape:
    custom:
      followers:
      - bearing_deg: 0.0
        l_m: 0.77
      - bearing_deg: -32.0
        l_m: 1.5
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 4.0
      kind: gerono
      laps: 0.5
      speed_mps: 0.34
  start:
    heading_deg: -170.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 2.22
    y_m: 0.0
    yaw_deg: 0.0
- name: r2
  start:
    x_m: -1.325
    y_m: -0.074
    yaw_deg: 147.0
- name: r3
  start:
    x_m: -0.819
    y_m: 1.077
    yaw_deg: 105.0
