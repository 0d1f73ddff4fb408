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
   data: [ 87.5306568101178, 0.0, 31.279587836801287, 0.0, 87.5306568101178, 31.95955453589787, 0.0, 0.0, 1.0 ]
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
   data: [ 84.11870985567307, 0.0, 31.459674131403204, 0.0, 84.11870985567307, 32.05463361400911, 0.0, 0.0, 1.0 ]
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
   data: [ 113.4944826200904, 0.0, 32.36447968355333, 0.0, 113.4944826200904, 31.75597488766151, 0.0, 0.0, 1.0 ]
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
