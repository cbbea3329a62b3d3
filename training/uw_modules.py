"""The paper's improved YOLOv8 modules, written so they train and export.

- `ECA`: efficient channel attention (Wang et al., CVPR 2020); its 1-D kernel size comes from
  the channel count, k = |log2(C)/2 + 1/2| rounded up to odd, and the layer is created in
  `__init__` (the paper's listing creates it lazily in `forward`, which hides it from the
  optimizer and from export).
- `GELANECA`: a GELAN block (Wang et al., YOLOv9: split, a chain of computational blocks whose
  every output is kept, concatenation, 1x1 fusion) followed by ECA. It keeps its channel count
  (C -> C), so it replaces C2f wherever the preceding layer sets the width; in the neck a 1x1
  Conv in the YAML does that.
- `UWAttention`: channel attention (shared MLP on average- and max-pooled descriptors) and
  spatial attention (7x7 conv on channel mean and max) applied in parallel and fused with
  learned softmax weights, plus the identity, after the backbone.
- `DSSPPF`: SPPF with depthwise-separable convolutions (the paper's listing does not run; this
  is the module it describes): DW 3x3 + PW 1x1 reduce, three chained 5x5 max-pools,
  concatenation, DW 3x3 + PW 1x1 expand.

`register()` makes the names visible to ultralytics' YAML parser (it resolves module names in
`ultralytics.nn.tasks`). Modules the parser does not know get their YAML arguments verbatim, so
the YAML passes the input width as the string `c2`, which the parser resolves to the previous
layer's output channels.
"""

import math

import torch
from torch import nn
from ultralytics.nn.modules import Conv, DWConv


def eca_kernel(channels: int, gamma: int = 2, b: int = 1) -> int:
    k = int(abs(math.log2(channels) / gamma + b / gamma))
    return k if k % 2 else k + 1


class ECA(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        k = eca_kernel(c)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.conv = nn.Conv1d(1, 1, kernel_size=k, padding=k // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pool(x).squeeze(-1).transpose(-1, -2)  # B, 1, C
        y = self.conv(y).transpose(-1, -2).unsqueeze(-1)  # B, C, 1, 1
        return x * y.sigmoid()


class _Block(nn.Module):
    """GELAN's computational block: two 3x3 convs with a residual."""

    def __init__(self, c: int):
        super().__init__()
        self.cv1 = Conv(c, c, 3)
        self.cv2 = Conv(c, c, 3)

    def forward(self, x):
        return x + self.cv2(self.cv1(x))


class GELANECA(nn.Module):
    def __init__(self, c: int, n: int = 1, e: float = 0.5):
        super().__init__()
        h = max(int(c * e) // 2, 8)  # width of each branch
        self.cv1 = Conv(c, 2 * h, 1)
        self.blocks = nn.ModuleList(_Block(h) for _ in range(n))
        self.cv2 = Conv((2 + n) * h, c, 1)
        self.eca = ECA(c)

    def forward(self, x):
        y = list(self.cv1(x).chunk(2, 1))
        for block in self.blocks:
            y.append(block(y[-1]))
        return self.eca(self.cv2(torch.cat(y, 1)))


class UWAttention(nn.Module):
    def __init__(self, c: int, reduction: int = 16, k: int = 7):
        super().__init__()
        hidden = max(c // reduction, 8)
        self.mlp = nn.Sequential(nn.Conv2d(c, hidden, 1, bias=False), nn.SiLU(), nn.Conv2d(hidden, c, 1, bias=False))
        self.spatial = nn.Conv2d(2, 1, k, padding=k // 2, bias=False)
        self.fusion = nn.Parameter(torch.zeros(2))  # softmax -> equal weights at start

    def forward(self, x):
        channel = (self.mlp(x.mean((2, 3), keepdim=True)) + self.mlp(x.amax((2, 3), keepdim=True))).sigmoid()
        spatial = self.spatial(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)).sigmoid()
        w = self.fusion.softmax(0)
        return x + w[0] * (x * channel) + w[1] * (x * spatial)


class DSSPPF(nn.Module):
    def __init__(self, c: int, k: int = 5):
        super().__init__()
        h = c // 2
        self.reduce = nn.Sequential(DWConv(c, c, 3), Conv(c, h, 1))
        self.pool = nn.MaxPool2d(k, stride=1, padding=k // 2)
        self.expand = nn.Sequential(DWConv(4 * h, 4 * h, 3), Conv(4 * h, c, 1))

    def forward(self, x):
        y = [self.reduce(x)]
        for _ in range(3):
            y.append(self.pool(y[-1]))
        return self.expand(torch.cat(y, 1))


def register() -> None:
    from ultralytics.nn import tasks

    for module in (ECA, GELANECA, UWAttention, DSSPPF):
        setattr(tasks, module.__name__, module)


register()
