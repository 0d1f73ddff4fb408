%YAML:1.0
---
names:
   - "cam00"
   - "cam01"
   - "cam02"
   - "cam03"
K_cam00: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 87.53065681011785, 0.0, 31.27958783680129, 0.0, 87.53065681011785, 31.959554535897873, 0.0, 0.0, 1.0 ]
dist_cam00: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.0, 0.0, 0.0, 0.0, 0.0 ]
H_cam00: 64
W_cam00: 64
K_cam01: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 84.11870985567307, 0.0, 31.4596741314032, 0.0, 84.11870985567307, 32.05463361400912, 0.0, 0.0, 1.0 ]
dist_cam01: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.0, 0.0, 0.0, 0.0, 0.0 ]
H_cam01: 64
W_cam01: 64
K_cam02: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 113.49448262009042, 0.0, 32.36447968355333, 0.0, 113.49448262009042, 31.755974887661516, 0.0, 0.0, 1.0 ]
dist_cam02: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.0, 0.0, 0.0, 0.0, 0.0 ]
H_cam02: 64
W_cam02: 64
K_cam03: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 86.39387580273329, 0.0, 30.784295653056667, 0.0, 86.39387580273329, 30.35936576638293, 0.0, 0.0, 1.0 ]
dist_cam03: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.0, 0.0, 0.0, 0.0, 0.0 ]
H_cam03: 64
W_cam03: 64
