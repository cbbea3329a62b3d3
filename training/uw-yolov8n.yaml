# uw-yolov8n: the paper's improved YOLOv8n (see uw_modules.py). Same stem, strides, widths and
# Detect head as yolov8n; C2f -> GELANECA (width set by the Conv before it), UW-Attention after
# the backbone, SPPF -> DSSPPF. Custom modules take their width as "c2" (the previous layer's
# output channels) and their depth explicitly (yolov8n's 3/6/6/3 repeats at depth 0.33).
nc: 3
scales:
  n: [0.33, 0.25, 1024]

backbone:
  - [-1, 1, Conv, [64, 3, 2]] # 0-P1/2
  - [-1, 1, Conv, [128, 3, 2]] # 1-P2/4
  - [-1, 1, GELANECA, [c2, 1]]
  - [-1, 1, Conv, [256, 3, 2]] # 3-P3/8
  - [-1, 1, GELANECA, [c2, 2]]
  - [-1, 1, Conv, [512, 3, 2]] # 5-P4/16
  - [-1, 1, GELANECA, [c2, 2]]
  - [-1, 1, Conv, [1024, 3, 2]] # 7-P5/32
  - [-1, 1, GELANECA, [c2, 1]]
  - [-1, 1, DSSPPF, [c2, 5]] # 9
  - [-1, 1, UWAttention, [c2]] # 10

head:
  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 6], 1, Concat, [1]] # cat backbone P4
  - [-1, 1, Conv, [512, 1, 1]]
  - [-1, 1, GELANECA, [c2, 1]] # 14

  - [-1, 1, nn.Upsample, [None, 2, "nearest"]]
  - [[-1, 4], 1, Concat, [1]] # cat backbone P3
  - [-1, 1, Conv, [256, 1, 1]]
  - [-1, 1, GELANECA, [c2, 1]] # 18 (P3/8-small)

  - [-1, 1, Conv, [256, 3, 2]]
  - [[-1, 14], 1, Concat, [1]] # cat head P4
  - [-1, 1, Conv, [512, 1, 1]]
  - [-1, 1, GELANECA, [c2, 1]] # 22 (P4/16-medium)

  - [-1, 1, Conv, [512, 3, 2]]
  - [[-1, 10], 1, Concat, [1]] # cat head P5
  - [-1, 1, Conv, [1024, 1, 1]]
  - [-1, 1, GELANECA, [c2, 1]] # 26 (P5/32-large)

  - [[18, 22, 26], 1, Detect, [nc]] # Detect(P3, P4, P5)
