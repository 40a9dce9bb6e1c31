duration_s: 36.3
formation:
- shape:
    custom:
      followers:
      - bearing_deg: -0.0
        l_m: 1.44
  t_s: 0
name: generated
reference:
  segments:
  - line:
      duration_s: 21.4
      speed_mps: 0.39
  - circle:
      direction: ccw
      radius_m: 1.61
      speed_mps: 0.39
      turns: 0.35
  start:
    heading_deg: 0.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -0.722
    y_m: -1.983
    yaw_deg: -0.0
- name: r2
  start:
    x_m: 1.89
    y_m: -1.113
    yaw_deg: 54.0
