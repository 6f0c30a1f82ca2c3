"""Transformer blocks of MDT: a non-causal encoder and a causal, cross-attending decoder (pre-LN, GPT style).

No positional embeddings live here: the encoder is permutation equivariant and the decoder's only notion
of order is its causal mask; the caller adds positions to the tokens if it wants them.
"""

import contextlib
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.attention import SDPBackend, sdpa_kernel

ATTN_DROPOUT = 0.3  # MDT paper and code: attention dropout 0.3
RESID_DROPOUT = 0.1  # MDT paper and code: residual dropout 0.1
MLP_DROPOUT = 0.05  # MDT paper and code: MLP dropout 0.05
MLP_MULT = 4  # MDT: MLP hidden width 4x (GPT-2)
INIT_STD = 0.02  # MDT / nanoGPT: N(0, 0.02) weight init
SINUSOID_MAX_PERIOD = 10_000.0  # Vaswani et al. 2017; MDT code's sinusoidal sigma embedding


def attention_kernels(backend: str) -> contextlib.AbstractContextManager:
    """Where `scaled_dot_product_attention` runs: "auto" (PyTorch's choice) or "math" (matmuls and a
    softmax; for a few tokens on a CPU the flash kernel's per-call cost outweighs its gain)."""
    if backend == "math":
        return sdpa_kernel(SDPBackend.MATH)
    if backend != "auto":
        raise ValueError(f"unknown attention backend {backend!r}; valid: auto, math")
    return contextlib.nullcontext()


class Attention(nn.Module):
    """Multi-head attention: self-attention when context is None, cross-attention to context otherwise."""

    def __init__(
        self, dim: int, n_heads: int, attn_dropout: float = ATTN_DROPOUT, resid_dropout: float = RESID_DROPOUT
    ):
        super().__init__()
        if dim % n_heads != 0:
            raise ValueError(f"dim ({dim}) must be divisible by n_heads ({n_heads})")
        self.n_heads = n_heads
        self.attn_dropout = attn_dropout
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.resid_dropout = nn.Dropout(resid_dropout)

    def _split_heads(self, t: Tensor) -> Tensor:
        batch, length, dim = t.shape
        return t.view(batch, length, self.n_heads, dim // self.n_heads).transpose(1, 2)

    def key_values(self, context: Tensor) -> tuple[Tensor, Tensor]:
        """The keys and values of context (B, Tk, dim), each (B, n_heads, Tk, dim / n_heads): what a
        caller that attends to the same context many times computes once (`forward`'s key_values)."""
        return tuple(map(self._split_heads, self.key_value(context).chunk(2, dim=-1)))

    def forward(
        self,
        x: Tensor,
        context: Tensor | None = None,
        mask: Tensor | None = None,
        causal: bool = False,
        key_values: tuple[Tensor, Tensor] | None = None,
    ) -> Tensor:
        """x (B, Tq, dim), context (B, Tk, dim) -> (B, Tq, dim).

        key_values: `key_values(context)` computed earlier, in place of context.
        mask: bool (Tq, Tk), True where query i may attend to key j. causal: query i sees keys 0..i
        (top-left aligned, also when Tk != Tq); combined with mask by logical and.
        """
        if context is not None and key_values is not None:
            raise ValueError("give context or its key_values, not both")
        if key_values is None:
            source = x if context is None else context
            if x.ndim != 3 or source.ndim != 3 or source.shape[0] != x.shape[0] or source.shape[2] != x.shape[2]:
                raise ValueError(
                    f"expected x (B, Tq, D) and context (B, Tk, D), got {tuple(x.shape)} and {tuple(source.shape)}"
                )
            key_values = self.key_values(source)
        k, v = key_values
        (batch, n_queries, dim), n_keys = x.shape, k.shape[2]
        if mask is not None and (mask.dtype != torch.bool or mask.shape != (n_queries, n_keys)):
            raise ValueError(
                f"mask must be bool of shape ({n_queries}, {n_keys}), got {mask.dtype} {tuple(mask.shape)}"
            )
        if causal and mask is not None:
            mask = mask & torch.ones(n_queries, n_keys, dtype=torch.bool, device=x.device).tril()
            causal = False
        y = F.scaled_dot_product_attention(
            self._split_heads(self.query(x)),
            k,
            v,
            attn_mask=mask,
            dropout_p=self.attn_dropout if self.training else 0.0,
            is_causal=causal,
        )
        y = y.transpose(1, 2).reshape(batch, n_queries, dim)
        return self.resid_dropout(self.proj(y))


class MLP(nn.Module):
    """Position-wise feed-forward: Linear -> GELU -> Linear -> dropout."""

    def __init__(self, dim: int, mult: int = MLP_MULT, dropout: float = MLP_DROPOUT):
        super().__init__()
        self.fc = nn.Linear(dim, mult * dim)
        self.proj = nn.Linear(mult * dim, dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.dropout(self.proj(F.gelu(self.fc(x))))


class EncoderBlock(nn.Module):
    """Pre-LN block: non-causal self-attention, then MLP, each as a residual."""

    def __init__(
        self,
        dim: int,
        n_heads: int,
        attn_dropout: float = ATTN_DROPOUT,
        resid_dropout: float = RESID_DROPOUT,
        mlp_dropout: float = MLP_DROPOUT,
    ):
        super().__init__()
        self.ln_attn = nn.LayerNorm(dim)
        self.attn = Attention(dim, n_heads, attn_dropout, resid_dropout)
        self.ln_mlp = nn.LayerNorm(dim)
        self.mlp = MLP(dim, dropout=mlp_dropout)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.ln_attn(x))
        return x + self.mlp(self.ln_mlp(x))


class AdaLNModulation(nn.Linear):
    """SiLU + Linear(dim, 6 dim) -> shift, scale, gate for self-attention and for the MLP, each (B, 1, dim).

    The block applies them as ``shift + LN(x) * scale`` (the MDT code's form) and ``x + gate * sublayer``.
    Initialised so the block starts as the identity: weight 0, bias 0 except scale's bias 1. Gates are 0,
    so the residual branches are off, while the sublayers see LN(x) unchanged; with scale at 0 as well
    (an all-zero Linear in this form) the sublayers would see only zeros and no gradient could reach
    the gates, leaving the branches dead. init_weights keeps this initialisation.
    """

    def __init__(self, dim: int):
        super().__init__(dim, 6 * dim)

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.weight)
        nn.init.zeros_(self.bias)
        dim = self.out_features // 6
        with torch.no_grad():
            self.bias[dim : 2 * dim].fill_(1.0)
            self.bias[4 * dim : 5 * dim].fill_(1.0)

    def forward(self, cond: Tensor) -> tuple[Tensor, ...]:
        return super().forward(F.silu(cond)).unsqueeze(1).chunk(6, dim=-1)


class DecoderBlock(nn.Module):
    """Pre-LN block: causal self-attention over the action tokens, cross-attention to memory, MLP.

    adaln: condition on cond (B, dim) by AdaLN shift/scale/gate around self-attention and MLP
    (cross-attention stays plain, as in the MDT code).
    causal_cross_attention: the MDT code's quirk of reusing the causal mask for cross-attention,
    so action token i sees only memory tokens 0..i.
    """

    def __init__(
        self,
        dim: int,
        n_heads: int,
        attn_dropout: float = ATTN_DROPOUT,
        resid_dropout: float = RESID_DROPOUT,
        mlp_dropout: float = MLP_DROPOUT,
        adaln: bool = False,
        causal_cross_attention: bool = False,
    ):
        super().__init__()
        self.causal_cross_attention = causal_cross_attention
        self.ln_self = nn.LayerNorm(dim)
        self.self_attn = Attention(dim, n_heads, attn_dropout, resid_dropout)
        self.ln_cross = nn.LayerNorm(dim)
        self.cross_attn = Attention(dim, n_heads, attn_dropout, resid_dropout)
        self.ln_mlp = nn.LayerNorm(dim)
        self.mlp = MLP(dim, dropout=mlp_dropout)
        self.modulation = AdaLNModulation(dim) if adaln else None

    def forward(
        self,
        x: Tensor,
        memory: Tensor | None = None,
        cond: Tensor | None = None,
        *,
        memory_kv: tuple[Tensor, Tensor] | None = None,
        modulation: tuple[Tensor, ...] | None = None,
    ) -> Tensor:
        """x (B, T, dim) action tokens, memory (B, M, dim) encoder tokens, cond (B, dim) iff adaln.

        memory_kv: `cross_attn.key_values(memory)`, in place of memory; modulation: `modulation(cond)`
        (each (B or 1, 1, dim)), in place of cond.
        """
        if self.modulation is None and (cond is not None or modulation is not None):
            raise ValueError("cond / modulation are only for adaln=True")
        if self.modulation is not None and (cond is None) == (modulation is None):
            raise ValueError("adaln=True needs exactly one of cond (B, dim) and modulation")
        if cond is not None and (cond.ndim != 2 or cond.shape[0] != x.shape[0]):
            raise ValueError(f"cond must have shape (B, dim) with B = {x.shape[0]}, got {tuple(cond.shape)}")
        if self.modulation is None:
            shift_attn = shift_mlp = 0.0
            scale_attn = gate_attn = scale_mlp = gate_mlp = 1.0
        else:
            modulation = self.modulation(cond) if modulation is None else modulation
            shift_attn, scale_attn, gate_attn, shift_mlp, scale_mlp, gate_mlp = modulation
        x = x + gate_attn * self.self_attn(shift_attn + self.ln_self(x) * scale_attn, causal=True)
        x = x + self.cross_attn(
            self.ln_cross(x), context=memory, causal=self.causal_cross_attention, key_values=memory_kv
        )
        return x + gate_mlp * self.mlp(shift_mlp + self.ln_mlp(x) * scale_mlp)


class TransformerEncoder(nn.Module):
    """Stack of EncoderBlocks with a final LayerNorm: (B, T, dim) -> (B, T, dim)."""

    def __init__(
        self,
        dim: int,
        n_layers: int,
        n_heads: int,
        attn_dropout: float = ATTN_DROPOUT,
        resid_dropout: float = RESID_DROPOUT,
        mlp_dropout: float = MLP_DROPOUT,
    ):
        super().__init__()
        self.blocks = nn.ModuleList(
            EncoderBlock(dim, n_heads, attn_dropout, resid_dropout, mlp_dropout) for _ in range(n_layers)
        )
        self.ln_final = nn.LayerNorm(dim)
        init_weights(self)

    def forward(self, x: Tensor) -> Tensor:
        for block in self.blocks:
            x = block(x)
        return self.ln_final(x)


class TransformerDecoder(nn.Module):
    """Stack of DecoderBlocks with a final LayerNorm: (B, T, dim), memory (B, M, dim) -> (B, T, dim)."""

    def __init__(
        self,
        dim: int,
        n_layers: int,
        n_heads: int,
        attn_dropout: float = ATTN_DROPOUT,
        resid_dropout: float = RESID_DROPOUT,
        mlp_dropout: float = MLP_DROPOUT,
        adaln: bool = False,
        causal_cross_attention: bool = False,
    ):
        super().__init__()
        self.blocks = nn.ModuleList(
            DecoderBlock(dim, n_heads, attn_dropout, resid_dropout, mlp_dropout, adaln, causal_cross_attention)
            for _ in range(n_layers)
        )
        self.ln_final = nn.LayerNorm(dim)
        init_weights(self)

    def memory_key_values(self, memory: Tensor) -> list[tuple[Tensor, Tensor]]:
        """Each block's cross-attention keys and values of memory (B, M, dim)."""
        return [block.cross_attn.key_values(memory) for block in self.blocks]

    def modulations(self, cond: Tensor) -> list[tuple[Tensor, ...]]:
        """Each block's AdaLN shift, scale and gate tensors for cond (N, dim), each (N, 1, dim)."""
        return [block.modulation(cond) for block in self.blocks]

    def forward(
        self,
        x: Tensor,
        memory: Tensor | None = None,
        cond: Tensor | None = None,
        *,
        memory_kv: list[tuple[Tensor, Tensor]] | None = None,
        modulations: list[tuple[Tensor, ...]] | None = None,
    ) -> Tensor:
        """x (B, T, dim), memory (B, M, dim), cond (B, dim) iff adaln; memory_kv / modulations: their
        per-block `memory_key_values` / `modulations`, computed once for many calls (a denoising loop)."""
        if (memory is None) == (memory_kv is None):
            raise ValueError("give exactly one of memory and memory_kv")
        for i, block in enumerate(self.blocks):
            x = block(
                x,
                memory,
                cond,
                memory_kv=None if memory_kv is None else memory_kv[i],
                modulation=None if modulations is None else modulations[i],
            )
        return self.ln_final(x)


class SinusoidalEmbedding(nn.Module):
    """One scalar per batch element (B,) -> (B, dim): [sin(v f_k), cos(v f_k)], f_k geometric in [1/10000, 1]."""

    def __init__(self, dim: int):
        super().__init__()
        if dim < 4 or dim % 2 != 0:
            raise ValueError(f"dim must be even and >= 4, got {dim}")
        self.dim = dim

    def forward(self, values: Tensor) -> Tensor:
        if values.ndim != 1:
            raise ValueError(f"expected one value per batch element, shape (B,), got {tuple(values.shape)}")
        half = self.dim // 2
        exponents = torch.arange(half, device=values.device, dtype=torch.float32) / (half - 1)
        angles = values.float()[:, None] * torch.exp(-math.log(SINUSOID_MAX_PERIOD) * exponents)
        out_dtype = values.dtype if values.is_floating_point() else torch.get_default_dtype()
        return torch.cat([angles.sin(), angles.cos()], dim=-1).to(out_dtype)


class SigmaEmbedding(nn.Module):
    """Noise-level embedding from c_noise (B,): sinusoidal(dim) -> Linear(dim, m dim) -> Mish -> Linear(m dim, dim).

    m = hidden_mult: 2 in the MDT code (docs/mdt.md); the paper-sized presets use 1.
    """

    def __init__(self, dim: int, hidden_mult: int = 2):
        super().__init__()
        self.sinusoid = SinusoidalEmbedding(dim)
        self.fc = nn.Linear(dim, hidden_mult * dim)
        self.proj = nn.Linear(hidden_mult * dim, dim)

    def forward(self, c_noise: Tensor) -> Tensor:
        return self.proj(F.mish(self.fc(self.sinusoid(c_noise))))


def init_weights(module: nn.Module) -> None:
    """nanoGPT init for module and all its submodules: Linear/Embedding N(0, 0.02), zero biases, LayerNorm 1/0.

    AdaLNModulation layers are reset to their own identity-at-init values instead. Call on the root model.
    """
    for m in module.modules():
        if isinstance(m, AdaLNModulation):
            m.reset_parameters()
        elif isinstance(m, (nn.Linear, nn.Embedding)):
            nn.init.normal_(m.weight, mean=0.0, std=INIT_STD)
            if getattr(m, "bias", None) is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            if m.weight is not None:
                nn.init.ones_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
