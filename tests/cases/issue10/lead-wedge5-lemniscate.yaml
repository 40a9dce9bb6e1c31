name: wedge5-lemniscate
duration_s: 90
robots:
  - {name: a, start: {x_m: 0.0, y_m: 0.0, yaw_deg: 45}}
  - {name: b, start: {x_m: -1.0, y_m: 0.8, yaw_deg: 45}}
  - {name: c, start: {x_m: -1.0, y_m: -0.8, yaw_deg: 45}}
  - {name: d, start: {x_m: -2.0, y_m: 1.6, yaw_deg: 45}}
  - {name: e, start: {x_m: -2.0, y_m: -1.6, yaw_deg: 45}}
reference:
  start: {x_m: 0.0, y_m: 0.0, heading_deg: 45}
  segments:
    - lemniscate: {half_width_m: 6.0, speed_mps: 0.4, laps: 1, kind: gerono}
formation:
  - t_s: 0
    shape: {wedge: {spacing_m: 1.0, opening_deg: 90}}
