duration_s: 41.8
formation:
- shape:
    line_abreast:
      spacing_m: 1.19
  t_s: 0
name: generated
reference:
  segments:
  - line:
      duration_s: 16.0
      speed_mps: 0.35
  - polyline:
      pause_s: 0.2
      points_m:
      - - 3.819
        - 4.096
      - - 7.229
        - 7.752
      - - 9.178
        - 7.302
      speed_mps: 0.35
      turn_rate_dps: 16.0
  start:
    heading_deg: 47.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -1.624
    y_m: -0.142
    yaw_deg: 167.0
- name: r2
  start:
    x_m: -0.37
    y_m: 0.82
    yaw_deg: -140.0
