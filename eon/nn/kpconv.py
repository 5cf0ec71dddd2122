"""Rigid kernel point convolution (KPConv, Thomas et al. 2019) and its C_N-equivariant lift.

A KPConv output at a centre point is ``sum_n sum_k h(x_n - p_k) W_k f_n`` over the neighbours n
(relative positions x_n = neighbour - centre) and kernel points p_k, with the linear influence
``h(y) = max(1 - |y| / extent, 0)`` and ``extent = radius / 2.5``. Aggregation is a plain sum over
neighbours (no normalisation; a BatchNorm follows in the backbones) and there is no bias.

Kernel point disposition (fixed, deterministic, no random state): one point at the centre and
``num_kernel_points - 1`` points on the sphere of radius ``0.66 * radius``, placed by the golden
angle spiral (point i at height ``z_i = 1 - (2i + 1) / M`` and azimuth ``i * pi * (3 - sqrt(5))``).
The spiral spreads the points nearly uniformly without an optimisation step.

The equivariant lift uses a disposition closed under C_N where the count allows one (the centre,
0-2 poles and rings of N points: N=4 with 15 points is the centre, both poles and 3 rings of 4).
Rotating a closed disposition by g only permutes its points, so ``h(g^-1 x - p_k) = h(x -
p_{sigma_g(k)})``: one influence per neighbourhood serves every branch (exact for multiples of
90 degrees): each branch reads its columns permuted. Other counts keep the spiral and compute
the influence once per branch.

The contraction over neighbours has two implementations with the same result to float rounding
(``impl``; the same parameters and buffers, so a checkpoint loads in either): "dense" multiplies
the whole influence [K,n] with the features; "sparse" (`sparse_kernel_sum`) sums only the
(centre, kernel point, neighbour) triples of non-zero influence, a few percent of them, as a
neighbour lies within ``extent`` of few kernel points. Both share the influence and the weight
application. On a CPU the sparse contraction is faster at the largest C_4 layer but not over a
whole training step, where the weight application dominates (docs/results.md, `make bench` and
bench/contraction_bench.py), so "dense" is the default.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from eon.geometry.group import rotate_points_by_element

KERNEL_SHELL_FRACTION = 0.66
EXTENT_DIVISOR = 2.5
IMPLEMENTATIONS = ("dense", "sparse")


def kernel_point_disposition(radius: float, num_kernel_points: int = 15, num_rotations: int = 1) -> Tensor:
    """[K,3] kernel points: the centre, then K-1 points on the sphere of ``0.66 * radius``.

    The shell is the golden spiral, or with ``num_rotations`` N > 1 and K-1 = poles + N * rings
    (0 <= poles <= 2) the C_N-closed disposition: the poles, then rings of N points (ring r at
    the spiral's height and azimuth for r rings, turned by every element of C_N).
    """
    if num_kernel_points < 1:
        raise ValueError(f"num_kernel_points must be >= 1, got {num_kernel_points}")
    if not radius > 0:
        raise ValueError(f"KPConv radius must be positive, got {radius}")
    if num_rotations < 1:
        raise ValueError(f"num_rotations must be >= 1, got {num_rotations}")
    shell = num_kernel_points - 1
    poles = shell % num_rotations if num_rotations > 1 else None
    if poles is None or poles > 2 or shell - poles == 0:
        points = [[0.0, 0.0, 0.0], *_golden_spiral(shell)]
        return torch.tensor(points, dtype=torch.float32) * (KERNEL_SHELL_FRACTION * radius)
    points = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]][: 1 + poles], dtype=torch.float32)
    rings = torch.tensor(_golden_spiral((shell - poles) // num_rotations), dtype=torch.float32)
    turned = [rotate_points_by_element(rings, g, num_rotations) for g in range(num_rotations)]
    points = torch.cat([points, torch.stack(turned, dim=1).reshape(-1, 3)])  # ring by ring, g inner
    return points * (KERNEL_SHELL_FRACTION * radius)


def _golden_spiral(count: int) -> list[list[float]]:
    golden_angle = math.pi * (3.0 - math.sqrt(5.0))
    points = []
    for i in range(count):
        z = 1.0 - (2.0 * i + 1.0) / count
        r = math.sqrt(max(0.0, 1.0 - z * z))
        points.append([r * math.cos(i * golden_angle), r * math.sin(i * golden_angle), z])
    return points


def kernel_permutation(kernel_points: Tensor, num_rotations: int) -> Tensor | None:
    """[N,K] long ``sigma`` with ``g . p_k = p_{sigma[g, k]}``, or None when the kernel points
    [K,3] are not closed under C_N (matched to 1e-6 of the radius; bitwise for multiples of 90
    degrees)."""
    scale = float(kernel_points.norm(dim=-1).max().clamp_min(1e-12))
    rows = []
    for g in range(num_rotations):
        d = torch.cdist(rotate_points_by_element(kernel_points, g, num_rotations).double(), kernel_points.double())
        nearest = d.min(dim=1)
        if bool((nearest.values > 1e-6 * scale).any()) or nearest.indices.unique().numel() != len(kernel_points):
            return None
        rows.append(nearest.indices)
    return torch.stack(rows)


def kernel_influence(rel_xyz: Tensor, kernel_points: Tensor, extent: float) -> Tensor:
    """Linear influence [..., K, n] of kernel points [K,3] on relative positions [..., n, 3]
    (kernel-major: the layout the contraction over neighbours reads)."""
    # squared distance from coordinate differences, so exact rotations give identical values
    rel = rel_xyz.unsqueeze(-3)  # [..., 1, n, 3]
    d2 = (rel[..., 0] - kernel_points[:, 0:1]) ** 2
    d2 = d2 + (rel[..., 1] - kernel_points[:, 1:2]) ** 2
    d2 = d2 + (rel[..., 2] - kernel_points[:, 2:3]) ** 2
    # the clamp keeps the gradient finite when a neighbour sits exactly on a kernel point
    return torch.clamp(1.0 - torch.sqrt(d2.clamp_min(1e-20)) / extent, min=0.0)


def sparse_kernel_sum(influence: Tensor, features: Tensor, branch_order: Tensor | None = None) -> Tensor:
    """``influence @ features`` from the non-zero influence only: [..., K, n] x [..., n, Cin] ->
    [..., K, Cin] (leading axes broadcast). With ``branch_order`` [G,K] and branch-major features
    [..., G, n, Cin], row k of branch g sums influence row ``branch_order[g, k]`` -> [..., G, K, Cin].

    Each (centre, branch, row) slot sums h * f[neighbour] over its non-zero influence in neighbour
    order. Rotating a neighbourhood by a group element only permutes the influence rows, so a slot
    of the rotated run adds the same numbers in the same order as its counterpart: the C_N layer
    stays bitwise equivariant. Gradients reach the features and the non-zero influence (its zeros
    come from the clamp in `kernel_influence`, flat there). On the CPU one compiled pass skips the
    zeros (`_CompiledKernelSum`); elsewhere the non-zero triples are found once, serve every branch,
    and one fused gather-scale-sum adds them (`_triple_kernel_sum`).
    """
    k_count, n = influence.shape[-2:]
    plain = branch_order is None
    if plain:  # one branch reading the rows in order
        features = features.unsqueeze(-3)
        branch_order = torch.arange(k_count, device=influence.device).unsqueeze(0)
    g_count, cin = branch_order.shape[0], features.shape[-1]
    lead = torch.broadcast_shapes(influence.shape[:-2], features.shape[:-3])
    influence = influence.expand(*lead, k_count, n)
    features = features.expand(*lead, g_count, n, cin)
    if influence.device.type == "cpu" and influence.dtype in (torch.float32, torch.float64) \
            and features.dtype == influence.dtype:
        weighted = _CompiledKernelSum.apply(influence.reshape(-1, k_count, n), features.reshape(-1, g_count, n, cin),
                                            branch_order)
    else:
        weighted = _triple_kernel_sum(influence.reshape(-1), features.reshape(-1, cin), branch_order, k_count, n)
    weighted = weighted.view(*lead, g_count, k_count, cin)
    return weighted.squeeze(-3) if plain else weighted


class _CompiledKernelSum(torch.autograd.Function):
    """The CPU sparse sum, compiled by numba (`eon.ops.cpu_fast.kernel_sum_np`): influence [M,K,n],
    features [M,G,n,C], order [G,K] -> [M,G,K,C]; one pass over the influence that skips its
    zeros, forward and backward, with no index tensors built."""

    @staticmethod
    def forward(ctx, influence, features, order):
        from eon.ops.cpu_fast import kernel_sum_np

        influence, features = influence.detach().contiguous(), features.detach().contiguous()
        order = order.to(torch.int64).contiguous()
        ctx.save_for_backward(influence, features, order)
        return torch.from_numpy(kernel_sum_np(influence.numpy(), features.numpy(), order.numpy()))

    @staticmethod
    def backward(ctx, grad):
        from eon.ops.cpu_fast import kernel_sum_backward_np

        influence, features, order = ctx.saved_tensors
        need_influence, need_features = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_features, grad_influence = kernel_sum_backward_np(
            influence.numpy(), features.numpy(), order.numpy(), grad.contiguous().numpy(), need_features,
            need_influence)
        return (None if grad_influence is None else torch.from_numpy(grad_influence),
                None if grad_features is None else torch.from_numpy(grad_features), None)


def _triple_kernel_sum(influence: Tensor, features: Tensor, branch_order: Tensor, k_count: int, n: int) -> Tensor:
    """The sparse sum from the non-zero triples as torch ops (any device): influence (M, K, n)
    flat, features [(M, G, n), Cin] -> [(M, G, K), Cin]."""
    g_count = branch_order.shape[0]
    nz = influence.nonzero().squeeze(1)  # [T], ordered by centre, kernel point, neighbour
    centre, kernel, neighbour = nz // (k_count * n), nz // n % k_count, nz % n
    branch = centre.unsqueeze(1) * g_count + torch.arange(g_count, device=nz.device)  # [T,G]: (centre, g)
    rows = (branch * n + neighbour.unsqueeze(1)).flatten()  # the feature row of each (triple, branch)
    slots = (branch * k_count + branch_order.argsort(dim=1)[:, kernel].T).flatten()  # its weighted row
    weights = influence.index_select(0, nz).unsqueeze(1).expand(-1, g_count).flatten()
    return _SlotSum.apply(features, weights, rows, slots, len(features) // n * k_count)  # M*G*K slots


def _slot_sum(table: Tensor, weights: Tensor, rows: Tensor, slots: Tensor, num_slots: int) -> Tensor:
    """[num_slots, C]: slot s sums weights[e] * table[rows[e]] over the entries e with slots[e] == s,
    in entry order (the stable sort keeps it; ``embedding_bag`` adds each bag's rows in turn)."""
    order = torch.argsort(slots, stable=True)
    counts = torch.bincount(slots, minlength=num_slots)
    return nn.functional.embedding_bag(rows[order], table.contiguous(), counts.cumsum(0) - counts, mode="sum",
                                       per_sample_weights=weights[order])


class _SlotSum(torch.autograd.Function):
    """`_slot_sum` with its transpose as the table's gradient: one fused gather-scale-sum each way
    (autograd through gather, multiply and scatter_add measured up to 1.5x slower per layer)."""

    @staticmethod
    def forward(ctx, table, weights, rows, slots, num_slots):
        ctx.save_for_backward(table, weights, rows, slots)
        return _slot_sum(table, weights, rows, slots, num_slots)

    @staticmethod
    def backward(ctx, grad):
        table, weights, rows, slots = ctx.saved_tensors
        grad_table = grad_weights = None
        if ctx.needs_input_grad[0]:
            grad_table = _slot_sum(grad, weights, slots, rows, len(table))
        if ctx.needs_input_grad[1]:
            grad_weights = (grad.index_select(0, slots) * table.index_select(0, rows)).sum(-1)
        return grad_table, grad_weights, None, None, None


class KPConv(nn.Module):
    """Rigid KPConv on grouped neighbourhoods.

    forward(rel_xyz [...,n,3] neighbour - centre, neighbor_features [...,n,Cin],
            valid_mask [...,n] bool, optional: False entries contribute nothing) -> [..., Cout]
    (the leading axes are typically [B,S]). ``impl``: "dense" or "sparse" contraction (module
    docstring).
    """

    def __init__(self, in_channels: int, out_channels: int, radius: float, num_kernel_points: int = 15,
                 impl: str = "dense"):
        super().__init__()
        if in_channels < 1 or out_channels < 1:
            raise ValueError(f"KPConv needs positive channel counts, got {in_channels} -> {out_channels}")
        if impl not in IMPLEMENTATIONS:
            raise ValueError(f"KPConv impl must be one of {', '.join(map(repr, IMPLEMENTATIONS))}, got {impl!r}")
        self.impl = impl
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.radius = float(radius)
        self.extent = self.radius / EXTENT_DIVISOR
        self.register_buffer("kernel_points", kernel_point_disposition(radius, num_kernel_points))
        self.weight = nn.Parameter(torch.empty(num_kernel_points, in_channels, out_channels))
        # fan-in = K * Cin, as for a linear layer on the kernel-weighted features
        bound = 1.0 / math.sqrt(num_kernel_points * in_channels)
        nn.init.uniform_(self.weight, -math.sqrt(3.0) * bound, math.sqrt(3.0) * bound)

    @property
    def num_kernel_points(self) -> int:
        return self.kernel_points.shape[0]

    def _check(self, rel_xyz: Tensor, neighbor_features: Tensor) -> None:
        if rel_xyz.shape[-1] != 3:
            raise ValueError(f"KPConv rel_xyz must end in 3 coordinates, got {list(rel_xyz.shape)}")
        if neighbor_features.shape[-1] != self.in_channels:
            raise ValueError(
                f"KPConv expects {self.in_channels} input feature channels, got {neighbor_features.shape[-1]}"
            )

    def _contract(self, influence: Tensor, features: Tensor, valid_mask: Tensor | None,
                  branch_order: Tensor | None = None) -> Tensor:
        """sum_n sum_k influence[k,n] W_k f_n: influence [..., K, n], features [..., n, Cin] -> [..., Cout].

        With ``branch_order`` [G,K] branch g weights kernel row ``branch_order[g, k]`` by W_k
        (-> [..., G, Cout]), for branch-major features [..., G, n, Cin] or plain ones shared by
        every branch (the lift reads one weighted feature in every branch's order).
        """
        if valid_mask is not None:
            influence = influence * valid_mask.unsqueeze(-2).to(influence.dtype)
        branch_major = branch_order is not None and features.dim() > influence.dim()
        if self.impl == "sparse":
            weighted = sparse_kernel_sum(influence, features, branch_order if branch_major else None)
        else:
            if branch_major:  # [..., G, K, n]: every branch's rows in its order
                influence = influence.index_select(-2, branch_order.reshape(-1)).unflatten(-2, branch_order.shape)
            weighted = influence @ features  # [..., (G,) K, Cin]
        if branch_order is not None and not branch_major:  # the lift: one sum read in every branch's order
            weighted = weighted.index_select(-2, branch_order.reshape(-1)).unflatten(-2, branch_order.shape)
        return weighted.flatten(-2) @ self.weight.reshape(-1, self.out_channels)

    def forward(self, rel_xyz: Tensor, neighbor_features: Tensor, valid_mask: Tensor | None = None) -> Tensor:
        self._check(rel_xyz, neighbor_features)
        if rel_xyz.shape[:-1] != neighbor_features.shape[:-1]:
            raise ValueError(
                f"KPConv rel_xyz {list(rel_xyz.shape)} and features {list(neighbor_features.shape)} disagree"
            )
        return self._contract(kernel_influence(rel_xyz, self.kernel_points, self.extent), neighbor_features, valid_mask)


class EquivariantKPConv(KPConv):
    """C_N-equivariant KPConv: branch g is the plain KPConv on the neighbourhood rotated by g^-1.

    The same weights serve every branch (no copy). Rotating the input by g^-1 is the same as
    rotating the kernel points by g (paper eq. 1); with a C_N-closed disposition (see the module
    docstring) that is a permutation ``sigma_g`` of the kernel points, so the influence is computed
    once and branch g reads its columns in the order ``sigma_g``.

    forward(rel_xyz [B,S,n,3], neighbor_features [B,S,G,n,Cin] branch-major (`eon.ops.
    gather_by_branch`), or plain [B,S,n,Cin]: the first-layer lift, the same features for every
    branch; valid_mask [B,S,n] optional) -> [B,S,Cout,G].
    """

    def __init__(
        self, in_channels: int, out_channels: int, radius: float, num_rotations: int, num_kernel_points: int = 15,
        impl: str = "dense",
    ):
        super().__init__(in_channels, out_channels, radius, num_kernel_points, impl)
        if num_rotations < 1:
            raise ValueError(f"num_rotations must be >= 1, got {num_rotations}")
        self.num_rotations = num_rotations
        self.kernel_points = kernel_point_disposition(radius, num_kernel_points, num_rotations)
        self.register_buffer("sigma", kernel_permutation(self.kernel_points, num_rotations), persistent=False)

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        saved = state_dict.get(prefix + "kernel_points")
        if saved is not None and not torch.equal(saved.to(self.kernel_points), self.kernel_points):
            error_msgs.append(
                f"{prefix}kernel_points in the checkpoint differ from this layer's C_{self.num_rotations} kernel "
                "disposition (a checkpoint of an older EON, or of another group order): retrain it")
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    def forward(self, rel_xyz: Tensor, neighbor_features: Tensor, valid_mask: Tensor | None = None) -> Tensor:
        g_count = self.num_rotations
        lifted = neighbor_features.dim() == rel_xyz.dim()
        if not lifted and (neighbor_features.dim() != rel_xyz.dim() + 1 or neighbor_features.shape[-3] != g_count):
            raise ValueError(
                f"EquivariantKPConv expects branch-major features [B,S,{g_count},n,C], got {list(neighbor_features.shape)}"
            )
        self._check(rel_xyz, neighbor_features)
        per_branch = neighbor_features.shape[:-3] + neighbor_features.shape[-2:-1]
        if rel_xyz.shape[:-1] != (neighbor_features.shape[:-1] if lifted else per_branch):
            raise ValueError(
                f"EquivariantKPConv rel_xyz {list(rel_xyz.shape)} and features {list(neighbor_features.shape)} disagree"
            )
        if self.sigma is not None:  # branch g reads kernel point k's influence at sigma_g(k): one serves all
            influence = kernel_influence(rel_xyz, self.kernel_points, self.extent)  # [B,S,K,n], scene frame
            return self._contract(influence, neighbor_features, valid_mask, self.sigma).movedim(-2, -1)
        # not closed under C_N: the kernel influence of every rotated neighbourhood
        rotated = torch.stack([rotate_points_by_element(rel_xyz, -g, g_count) for g in range(g_count)], dim=-3)
        influence = kernel_influence(rotated, self.kernel_points, self.extent)  # [B,S,G,K,n]
        features = neighbor_features.unsqueeze(-3) if lifted else neighbor_features  # [B,S,G|1,n,Cin]
        mask = None if valid_mask is None else valid_mask.unsqueeze(-2)  # [B,S,1,n]
        return self._contract(influence, features, mask).movedim(-2, -1)  # [B,S,Cout,G]
