duration_s: 60.0
formation:
- shape:
    wedge:
      opening_deg: 55.0
      spacing_m: 1.27
  t_s: 0
name: generated
reference:
  segments:
  - eight:
      laps: 1.0
      radius_m: 3.0
      speed_mps: 0.33
  start:
    heading_deg: 64.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 2.127
    y_m: -0.733
    yaw_deg: -12.0
- name: r2
  start:
    x_m: 0.367
    y_m: -0.683
    yaw_deg: -0.0
- name: r3
  start:
    x_m: -1.007
    y_m: -1.27
    yaw_deg: 54.0
- name: r4
  start:
    x_m: -0.572
    y_m: -1.511
    yaw_deg: -111.0
- name: r5
  start:
    x_m: -1.144
    y_m: -2.539
    yaw_deg: 0.0
- name: r6
  start:
    x_m: -1.159
    y_m: -2.812
    yaw_deg: -0.0
- name: r7
  start:
    x_m: -0.768
    y_m: -4.195
    yaw_deg: 0.0
- name: r8
  start:
    x_m: -2.747
    y_m: -3.703
    yaw_deg: 75.0
