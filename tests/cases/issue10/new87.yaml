duration_s: 32.5
formation:
- shape:
    wedge:
      opening_deg: 70.0
      spacing_m: 1.49
  t_s: 0
name: generated
reference:
  segments:
  - circle:
      direction: cw
      radius_m: 7.89
      speed_mps: 0.37
      turns: 0.13
  - circle:
      direction: ccw
      radius_m: 3.29
      speed_mps: 0.37
      turns: 0.27
  start:
    heading_deg: -36.0
    x_m: 0.0
    y_m: 0.0
robots:
- name: r1
  start:
    x_m: 1.229
    y_m: 0.043
    yaw_deg: -155.0
- name: r2
  start:
    x_m: 0.295
    y_m: 1.409
    yaw_deg: 32.0
- name: r3
  start:
    x_m: -0.101
    y_m: -1.181
    yaw_deg: 180.0
- name: r4
  start:
    x_m: -0.08
    y_m: 2.818
    yaw_deg: -0.0
- name: r5
  start:
    x_m: -3.448
    y_m: -1.696
    yaw_deg: 104.0
- name: r6
  start:
    x_m: 0.615
    y_m: 4.226
    yaw_deg: 160.0
