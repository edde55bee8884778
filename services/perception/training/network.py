"""The project's panoptic scene-graph network: CNN backbone + FPN, a small query decoder, mask and relation heads.

MaskFormer-style: ``num_queries`` entity queries attend to stride-16 and stride-32 features; each query has
class logits and a mask embedding dotted with stride-4 pixel features; every ordered pair of queries
(i != j) is a relation slot whose predicate logits come from the two queries' embeddings and their masks'
pooled pixel features. Input is float32 RGB 0..255 (normalised inside), output the ONNX contract's four
tensors.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

MEAN = (123.675, 116.28, 103.53)
STD = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class NetConfig:
    num_classes: int  # without no-entity
    num_predicates: int  # without no-relation
    num_queries: int = 32
    widths: tuple[int, int, int, int, int] = (24, 40, 64, 112, 160)  # strides 2, 4, 8, 16, 32
    fpn_dim: int = 64  # pixel-decoder and mask-embedding width
    d_model: int = 128
    heads: int = 4
    layers: int = 3
    ffn: int = 256
    rel_dim: int = 128

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> NetConfig:
        values = dict(d)
        values["widths"] = tuple(values["widths"])  # type: ignore[arg-type]
        return cls(**values)  # type: ignore[arg-type]


def conv_bn(cin: int, cout: int, stride: int = 1, groups: int = 1, act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, 3, stride, 1, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class Block(nn.Module):
    """Residual block: 3x3 conv, depthwise 3x3, 1x1, BN, ReLU."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            conv_bn(c, c),
            conv_bn(c, c, groups=c),
            nn.Conv2d(c, c, 1, bias=False),
            nn.BatchNorm2d(c),
        )

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(x + self.body(x))


class Backbone(nn.Module):
    def __init__(self, widths: tuple[int, ...]) -> None:
        super().__init__()
        stages: list[nn.Module] = []
        cin = 3
        for i, c in enumerate(widths):
            blocks = 0 if i == 0 else (1 if i < 3 else 2)
            stages.append(nn.Sequential(conv_bn(cin, c, stride=2), *[Block(c) for _ in range(blocks)]))
            cin = c
        self.stages = nn.ModuleList(stages)

    def forward(self, x: Tensor) -> list[Tensor]:
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats  # strides 2, 4, 8, 16, 32


def sine_position(h: int, w: int, dim: int) -> Tensor:
    """(h*w, dim) 2-D sine positional encoding (DETR), a constant for a fixed input size."""
    quarter = dim // 4
    omega = 1.0 / (10000.0 ** (torch.arange(quarter, dtype=torch.float32) / quarter))
    ys = torch.arange(h, dtype=torch.float32)[:, None].expand(h, w).reshape(-1, 1) / max(h, 1) * 2 * math.pi
    xs = torch.arange(w, dtype=torch.float32)[None, :].expand(h, w).reshape(-1, 1) / max(w, 1) * 2 * math.pi
    return torch.cat([(ys * omega).sin(), (ys * omega).cos(), (xs * omega).sin(), (xs * omega).cos()], dim=1)


class DecoderLayer(nn.Module):
    """Cross-attention to image tokens, self-attention among queries, FFN (post-norm)."""

    def __init__(self, d: int, heads: int, ffn: int) -> None:
        super().__init__()
        self.cross = nn.MultiheadAttention(d, heads, batch_first=True)
        self.self_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(d, ffn), nn.ReLU(inplace=True), nn.Linear(ffn, d))
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)

    def forward(self, q: Tensor, q_pos: Tensor, mem: Tensor, mem_pos: Tensor) -> Tensor:
        q = self.n1(q + self.cross(q + q_pos, mem + mem_pos, mem, need_weights=False)[0])
        q = self.n2(q + self.self_attn(q + q_pos, q + q_pos, q, need_weights=False)[0])
        out: Tensor = self.n3(q + self.ffn(q))
        return out


class SceneGraphNet(nn.Module):
    """forward(image [B,3,H,W] 0..255) -> entity_logits [B,E,C+1], mask_logits [B,E,H/4,W/4], rel_pairs [R,2],
    rel_logits [B,R,P+1]; with ``aux=True`` also the per-layer (entity_logits, mask_logits, rel_logits)."""

    mean: Tensor  # buffers (register_buffer below)
    std: Tensor
    rel_pairs: Tensor

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)
        self.backbone = Backbone(w)
        self.lateral = nn.ModuleList(nn.Conv2d(c, cfg.fpn_dim, 1) for c in w[1:])
        self.smooth = nn.ModuleList(conv_bn(cfg.fpn_dim, cfg.fpn_dim) for _ in w[1:4])
        self.mem_proj = nn.ModuleList([nn.Conv2d(w[3], cfg.d_model, 1), nn.Conv2d(w[4], cfg.d_model, 1)])
        self.level_embed = nn.Parameter(torch.zeros(2, cfg.d_model))
        self.query_feat = nn.Parameter(torch.randn(cfg.num_queries, cfg.d_model) * 0.1)
        self.query_pos = nn.Parameter(torch.randn(cfg.num_queries, cfg.d_model) * 0.1)
        self.layers = nn.ModuleList(DecoderLayer(cfg.d_model, cfg.heads, cfg.ffn) for _ in range(cfg.layers))
        self.out_norm = nn.LayerNorm(cfg.d_model)
        self.class_head = nn.Linear(cfg.d_model, cfg.num_classes + 1)
        self.mask_embed = nn.Sequential(
            nn.Linear(cfg.d_model, cfg.d_model),
            nn.ReLU(inplace=True),
            nn.Linear(cfg.d_model, cfg.fpn_dim),
        )
        self.rel_subj = nn.Linear(cfg.d_model + cfg.fpn_dim + 4, cfg.rel_dim)
        self.rel_obj = nn.Linear(cfg.d_model + cfg.fpn_dim + 4, cfg.rel_dim)
        self.rel_out = nn.Sequential(
            nn.ReLU(inplace=True),
            nn.Linear(cfg.rel_dim, cfg.rel_dim),
            nn.ReLU(inplace=True),
            nn.Linear(cfg.rel_dim, cfg.num_predicates + 1),
        )
        e = cfg.num_queries
        ii, jj = torch.meshgrid(torch.arange(e), torch.arange(e), indexing="ij")
        off = ii != jj
        self.register_buffer("rel_pairs", torch.stack([ii[off], jj[off]], dim=1).to(torch.int64), persistent=False)

    def pixel_features(self, feats: list[Tensor]) -> Tensor:
        """Top-down FPN from stride 32 to stride 4; returns [B, fpn_dim, H/4, W/4]."""
        lat = [conv(f) for conv, f in zip(self.lateral, feats[1:], strict=True)]  # strides 4..32
        x: Tensor = lat[-1]
        for level in (2, 1, 0):
            x = lat[level] + F.interpolate(x, size=lat[level].shape[-2:], mode="nearest")
            x = self.smooth[level](x)
        return x

    def heads(self, q: Tensor, pix: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        q = self.out_norm(q)
        cls = self.class_head(q)
        masks = torch.einsum("bqc,bchw->bqhw", self.mask_embed(q), pix)
        # Mask-pooled pixel features and mask geometry (centre x/y, spread, area) feed the relation head.
        prob = masks.sigmoid()
        h, w = prob.shape[-2:]
        flat = prob.flatten(2)
        area = flat.sum(-1, keepdim=True) + 1e-4
        pooled = torch.einsum("bqn,bcn->bqc", flat, pix.flatten(2)) / area
        ys = torch.linspace(0.0, 1.0, h, device=q.device).view(1, 1, h, 1).expand(1, 1, h, w).reshape(1, 1, -1)
        xs = torch.linspace(0.0, 1.0, w, device=q.device).view(1, 1, 1, w).expand(1, 1, h, w).reshape(1, 1, -1)
        cy = (flat * ys).sum(-1, keepdim=True) / area
        cx = (flat * xs).sum(-1, keepdim=True) / area
        bottom = (flat * ys * ys).sum(-1, keepdim=True) / area - cy * cy
        geo = torch.cat([cx, cy, bottom.clamp_min(0).sqrt(), area / (h * w)], dim=-1)
        feat = torch.cat([q, pooled, geo], dim=-1)
        s = self.rel_subj(feat).index_select(1, self.rel_pairs[:, 0])
        o = self.rel_obj(feat).index_select(1, self.rel_pairs[:, 1])
        rel = self.rel_out(s + o)
        return cls, masks, rel

    def forward(self, image: Tensor, aux: bool = False) -> tuple[Tensor, ...]:
        x = (image - self.mean) / self.std
        feats = self.backbone(x)
        pix = self.pixel_features(feats)
        mems, poss = [], []
        for level, (proj, f) in enumerate(zip(self.mem_proj, feats[3:], strict=True)):
            m = proj(f)
            mems.append(m.flatten(2).transpose(1, 2))
            pos = sine_position(m.shape[-2], m.shape[-1], self.cfg.d_model).to(m.device)
            poss.append(pos[None] + self.level_embed[level])
        mem, mem_pos = torch.cat(mems, 1), torch.cat(poss, 1)
        b = image.shape[0]
        q = self.query_feat[None].expand(b, -1, -1)
        q_pos = self.query_pos[None].expand(b, -1, -1)
        aux_out: list[tuple[Tensor, Tensor, Tensor]] = []
        for i, layer in enumerate(self.layers):
            q = layer(q, q_pos, mem, mem_pos)
            if aux and i < len(self.layers) - 1:
                aux_out.append(self.heads(q, pix))
        cls, masks, rel = self.heads(q, pix)
        if aux:
            return cls, masks, self.rel_pairs, rel, aux_out  # type: ignore[return-value]
        return cls, masks, self.rel_pairs, rel


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
