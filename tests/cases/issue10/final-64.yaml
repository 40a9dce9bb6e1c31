duration_s: 51.7
formation:
- shape:
    column:
      spacing_m: 1.5
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: ccw
      radius_m: 6.33
      speed_mps: 0.41
      turns: 0.18
  - circle:
      direction: cw
      radius_m: 6.78
      speed_mps: 0.41
      turns: 0.33
  start:
    heading_deg: -179.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: -0.846
    y_m: -1.165
    yaw_deg: -118.0
- name: r2
  start:
    x_m: 0.241
    y_m: -0.588
    yaw_deg: 163.0
- name: r3
  start:
    x_m: 4.657
    y_m: 1.545
    yaw_deg: 2.0
- name: r4
  start:
    x_m: 3.405
    y_m: -0.036
    yaw_deg: 81.0
- name: r5
  start:
    x_m: 5.972
    y_m: -1.445
    yaw_deg: -0.0
- name: r6
  start:
    x_m: 7.756
    y_m: 1.456
    yaw_deg: 1.0
