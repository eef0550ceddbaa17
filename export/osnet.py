"""OSNet (Zhou et al., "Omni-Scale Feature Learning for Person Re-Identification", ICCV 2019).

Written for the export step; the module names follow torchreid's ``osnet_x1_0`` /
``osnet_x0_25`` so their checkpoints load with ``load_state_dict`` as they are
(torchreid is MIT-licensed; only its layer names and widths are taken over).

Layout: a 7x7 stem (stride 2) and a 3x3 max-pool (stride 2), three stages of two
omni-scale blocks each (the first two stages end in a 1x1 conv + 2x2 average pool), a 1x1
``conv5``: the feature map has stride 16 and ``channels[-1]`` channels. In eval mode the
descriptor is ``fc`` (Linear + BatchNorm1d + ReLU, ``feature_dim`` wide) of its global
average pool, which is what torchreid's ``forward`` returns when not training.
"""
from __future__ import annotations

from dataclasses import dataclass

# Widths of stem, conv2, conv3, conv4 (paper Table 1 and torchreid's osnet_x* builders).
OSNET_CHANNELS = {
    "osnet_x1_0": (64, 256, 384, 512),
    "osnet_x0_75": (48, 192, 288, 384),
    "osnet_x0_5": (32, 128, 192, 256),
    "osnet_x0_25": (16, 64, 96, 128),
}
BLOCKS_PER_STAGE = (2, 2, 2)
FEATURE_DIM = 512            # torchreid's default fc width
FEATURE_STRIDE = 16          # stem 2 x max-pool 2 x two transition pools 2 x 2
BOTTLENECK_REDUCTION = 4     # OSBlock mid channels = out / 4
GATE_REDUCTION = 16          # channel gate hidden width = in / 16
STREAMS = 4                  # lite 3x3 stacks of depth 1..4 (receptive fields 3, 5, 7, 9)


@dataclass(frozen=True)
class OSNetSpec:
    """What the exported graph promises: descriptor width, map channels and stride."""

    arch: str
    channels: tuple
    descriptor_dim: int = FEATURE_DIM
    feature_map_channels: int = 0
    feature_map_stride: int = FEATURE_STRIDE


def osnet_spec(arch: str) -> OSNetSpec:
    if arch not in OSNET_CHANNELS:
        raise ValueError(f"unknown OSNet architecture {arch!r} (known: {', '.join(OSNET_CHANNELS)})")
    ch = OSNET_CHANNELS[arch]
    return OSNetSpec(arch=arch, channels=ch, feature_map_channels=ch[-1])


def build_osnet(arch: str):
    """An OSNet feature extractor ``x -> (descriptor [B, 512], conv5 map [B, C, H/16, W/16])``
    whose ``state_dict()`` keys equal torchreid's (minus ``classifier.*``)."""
    import torch
    from torch import nn
    from torch.nn import functional as F

    spec = osnet_spec(arch)

    def conv_bn(cin, cout, k=1, stride=1, padding=0, groups=1, relu=True):
        """``.conv`` + ``.bn`` (+ ReLU): torchreid's ConvLayer / Conv1x1 / Conv1x1Linear keys."""
        class ConvBN(nn.Module):
            def __init__(self):
                super().__init__()
                self.conv = nn.Conv2d(cin, cout, k, stride=stride, padding=padding, groups=groups, bias=False)
                self.bn = nn.BatchNorm2d(cout)

            def forward(self, x):
                x = self.bn(self.conv(x))
                return F.relu(x) if relu else x
        return ConvBN()

    class LiteConv3x3(nn.Module):
        """Pointwise (linear) then depthwise 3x3, one BN + ReLU: the paper's Lite 3x3."""

        def __init__(self, c):
            super().__init__()
            self.conv1 = nn.Conv2d(c, c, 1, bias=False)
            self.conv2 = nn.Conv2d(c, c, 3, padding=1, groups=c, bias=False)
            self.bn = nn.BatchNorm2d(c)

        def forward(self, x):
            return F.relu(self.bn(self.conv2(self.conv1(x))))

    class ChannelGate(nn.Module):
        """Unified aggregation gate, shared by the four streams of a block."""

        def __init__(self, c):
            super().__init__()
            self.fc1 = nn.Conv2d(c, c // GATE_REDUCTION, 1, bias=True)
            self.fc2 = nn.Conv2d(c // GATE_REDUCTION, c, 1, bias=True)

        def forward(self, x):
            g = F.adaptive_avg_pool2d(x, 1)
            return x * torch.sigmoid(self.fc2(F.relu(self.fc1(g))))

    class OSBlock(nn.Module):
        """1x1 reduce, four lite-3x3 streams of depth 1..4 gated and summed, 1x1 expand, residual."""

        def __init__(self, cin, cout):
            super().__init__()
            mid = cout // BOTTLENECK_REDUCTION
            self.conv1 = conv_bn(cin, mid)
            self.conv2a = LiteConv3x3(mid)
            # torchreid names the deeper streams conv2b/c/d, each an nn.Sequential of lite convs
            for depth, name in zip(range(2, STREAMS + 1), ("conv2b", "conv2c", "conv2d")):
                setattr(self, name, nn.Sequential(*[LiteConv3x3(mid) for _ in range(depth)]))
            self.gate = ChannelGate(mid)
            self.conv3 = conv_bn(mid, cout, relu=False)
            self.downsample = conv_bn(cin, cout, relu=False) if cin != cout else None

        def forward(self, x):
            x1 = self.conv1(x)
            x2 = sum(self.gate(s(x1)) for s in (self.conv2a, self.conv2b, self.conv2c, self.conv2d))
            identity = x if self.downsample is None else self.downsample(x)
            return F.relu(self.conv3(x2) + identity)

    def stage(cin, cout, n_blocks, reduce):
        layers = [OSBlock(cin if i == 0 else cout, cout) for i in range(n_blocks)]
        if reduce:  # transition: 1x1 conv then 2x2 average pool
            layers.append(nn.Sequential(conv_bn(cout, cout), nn.AvgPool2d(2, stride=2)))
        return nn.Sequential(*layers)

    class OSNet(nn.Module):
        def __init__(self):
            super().__init__()
            c0, c1, c2, c3 = spec.channels
            self.conv1 = conv_bn(3, c0, 7, stride=2, padding=3)
            self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
            self.conv2 = stage(c0, c1, BLOCKS_PER_STAGE[0], reduce=True)
            self.conv3 = stage(c1, c2, BLOCKS_PER_STAGE[1], reduce=True)
            self.conv4 = stage(c2, c3, BLOCKS_PER_STAGE[2], reduce=False)
            self.conv5 = conv_bn(c3, c3)
            self.fc = nn.Sequential(nn.Linear(c3, spec.descriptor_dim), nn.BatchNorm1d(spec.descriptor_dim),
                                    nn.ReLU())
            self.spec = spec

        def forward(self, x):
            fmap = self.conv5(self.conv4(self.conv3(self.conv2(self.maxpool(self.conv1(x))))))
            return self.fc(F.adaptive_avg_pool2d(fmap, 1).flatten(1)), fmap

    return OSNet()


def init_like_torchreid(model, seed: int) -> None:
    """Seeded random weights as torchreid initialises a fresh OSNet (Kaiming fan-out convs,
    unit BN, N(0, 0.01) linear layers); for tests and benches without a trained checkpoint."""
    import torch
    from torch import nn

    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu", generator=gen)
                if m.bias is not None:
                    m.bias.zero_()
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm1d)):
                m.weight.fill_(1.0)
                m.bias.zero_()
            elif isinstance(m, nn.Linear):
                m.weight.normal_(0.0, 0.01, generator=gen)
                m.bias.zero_()
