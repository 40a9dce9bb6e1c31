duration_s: 37.6
formation:
- shape:
    custom:
      followers:
      - bearing_deg: -0.0
        l_m: 1.62
  t_s: 0
name: generated
reference:
  segments:
  - lemniscate:
      half_width_m: 4.06
      kind: gerono
      laps: 0.5
      speed_mps: 0.37
  start:
    heading_deg: 0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -1.345
    y_m: -0.118
    yaw_deg: 6.0
- name: r2
  start:
    x_m: 0.634
    y_m: -2.022
    yaw_deg: -49.0
