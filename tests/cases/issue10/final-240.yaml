duration_s: 60.0
formation:
- shape:
    line_abreast:
      spacing_m: 0.98
  t_s: 0
name: generated
reference:
  segments:
  - eight:
      laps: 1.0
      radius_m: 3.49
      speed_mps: 0.45
  start:
    heading_deg: -165.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 2.35
    y_m: 0.041
    yaw_deg: -105.0
- name: r2
  start:
    x_m: -0.131
    y_m: -0.28
    yaw_deg: 78.0
- name: r3
  start:
    x_m: 1.875
    y_m: 0.872
    yaw_deg: 0.0
- name: r4
  start:
    x_m: 2.799
    y_m: -1.693
    yaw_deg: 77.0
- name: r5
  start:
    x_m: 1.153
    y_m: 1.893
    yaw_deg: -0.0
