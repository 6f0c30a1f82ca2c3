"""Transformer blocks: shapes, masks, equivariance, AdaLN initialisation, parameter counts."""

import math

import pytest
import torch
from torch import nn

from lerobot_mdt.transformer import (
    MLP,
    AdaLNModulation,
    Attention,
    DecoderBlock,
    EncoderBlock,
    SigmaEmbedding,
    SinusoidalEmbedding,
    TransformerDecoder,
    TransformerEncoder,
    init_weights,
)

DIM, HEADS, BATCH, N_ACTIONS, N_MEMORY = 32, 4, 3, 10, 13


def randn(*shape, seed=0):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed))


def make_decoder(**kwargs):
    torch.manual_seed(0)
    return TransformerDecoder(DIM, n_layers=2, n_heads=HEADS, **kwargs).eval()


def test_shapes():
    torch.manual_seed(0)
    x, memory, cond = randn(BATCH, N_ACTIONS, DIM), randn(BATCH, N_MEMORY, DIM, seed=1), randn(BATCH, DIM, seed=2)
    encoder = TransformerEncoder(DIM, n_layers=2, n_heads=HEADS)
    assert encoder(memory).shape == (BATCH, N_MEMORY, DIM)
    assert make_decoder()(x, memory).shape == (BATCH, N_ACTIONS, DIM)
    assert make_decoder(adaln=True, causal_cross_attention=True)(x, memory, cond).shape == (BATCH, N_ACTIONS, DIM)
    assert Attention(DIM, HEADS)(x, context=memory).shape == (BATCH, N_ACTIONS, DIM)
    assert SigmaEmbedding(DIM)(torch.randn(BATCH)).shape == (BATCH, DIM)


def test_attention_matches_softmax_reference_with_mask_and_causal():
    torch.manual_seed(0)
    attention = Attention(DIM, HEADS).eval()
    x, context = randn(BATCH, 5, DIM), randn(BATCH, 7, DIM, seed=1)
    mask = randn(5, 7, seed=2) > -0.5
    mask[:, 0] = True  # every query keeps at least key 0
    causal = torch.ones(5, 7, dtype=torch.bool).tril()

    def reference(allowed):
        head_dim = DIM // HEADS

        def heads(t):
            return t.view(BATCH, -1, HEADS, head_dim).transpose(1, 2)

        k, v = attention.key_value(context).chunk(2, dim=-1)
        scores = heads(attention.query(x)) @ heads(k).transpose(-1, -2) / math.sqrt(head_dim)
        weights = scores.masked_fill(~allowed, float("-inf")).softmax(dim=-1)
        return attention.proj((weights @ heads(v)).transpose(1, 2).reshape(BATCH, 5, DIM))

    torch.testing.assert_close(attention(x, context, mask=mask), reference(mask))
    torch.testing.assert_close(attention(x, context, causal=True), reference(causal))
    torch.testing.assert_close(attention(x, context, mask=mask, causal=True), reference(mask & causal))


def test_decoder_self_attention_is_causal():
    decoder, memory = make_decoder(), randn(BATCH, N_MEMORY, DIM, seed=1)
    x = randn(BATCH, N_ACTIONS, DIM)
    j = 6
    changed = x.clone()
    changed[:, j] += 1.0
    with torch.no_grad():
        before, after = decoder(x, memory), decoder(changed, memory)
    torch.testing.assert_close(after[:, :j], before[:, :j])
    assert not torch.allclose(after[:, j:], before[:, j:])


@pytest.mark.parametrize("causal_cross_attention", [True, False])
def test_causal_cross_attention_flag(causal_cross_attention):
    decoder = make_decoder(causal_cross_attention=causal_cross_attention)
    x, memory = randn(BATCH, N_ACTIONS, DIM), randn(BATCH, N_MEMORY, DIM, seed=1)
    with torch.no_grad():
        before = decoder(x, memory)
        for j in (4, N_MEMORY - 1):  # inside the action range and beyond it (memory is longer)
            changed = memory.clone()
            changed[:, j] += 1.0
            after = decoder(x, changed)
            if causal_cross_attention:
                torch.testing.assert_close(after[:, :j], before[:, :j])
                assert j >= N_ACTIONS or not torch.allclose(after[:, j:], before[:, j:])
            else:
                assert not torch.allclose(after[:, 0], before[:, 0])


def test_encoder_is_permutation_equivariant():
    torch.manual_seed(0)
    encoder = TransformerEncoder(DIM, n_layers=2, n_heads=HEADS).eval()
    x, perm = randn(BATCH, N_MEMORY, DIM), torch.randperm(N_MEMORY)
    with torch.no_grad():
        torch.testing.assert_close(encoder(x[:, perm]), encoder(x)[:, perm])


def test_adaln_block_starts_with_modulated_branches_off():
    """At init only the plain cross-attention residual remains, whatever cond is."""
    torch.manual_seed(0)
    block = DecoderBlock(DIM, HEADS, adaln=True).eval()
    init_weights(block)
    x, memory = randn(BATCH, N_ACTIONS, DIM), randn(BATCH, N_MEMORY, DIM, seed=1)
    with torch.no_grad():
        cross_only = x + block.cross_attn(block.ln_cross(x), context=memory)
        for seed in (2, 3):
            torch.testing.assert_close(block(x, memory, randn(BATCH, DIM, seed=seed)), cross_only)
        nn.init.zeros_(block.cross_attn.proj.weight)
        torch.testing.assert_close(block(x, memory, randn(BATCH, DIM, seed=4)), x)


@pytest.mark.parametrize("causal_cross_attention", [False, True])
def test_precomputed_memory_keys_and_modulations_give_the_decoders_output(causal_cross_attention):
    """What a denoising loop computes once (memory_key_values, modulations) stands in for memory and cond."""
    decoder = make_decoder(adaln=True, causal_cross_attention=causal_cross_attention)
    for block in decoder.blocks:  # off their identity initialisation, so that cond matters
        nn.init.normal_(block.modulation.weight, std=0.1)
    x, memory, cond = randn(BATCH, N_ACTIONS, DIM), randn(BATCH, N_MEMORY, DIM, seed=1), randn(BATCH, DIM, seed=2)
    with torch.no_grad():
        plain = decoder(x, memory, cond)
        kv, modulations = decoder.memory_key_values(memory), decoder.modulations(cond)
        torch.testing.assert_close(decoder(x, memory_kv=kv, modulations=modulations), plain)
        torch.testing.assert_close(decoder(x, memory_kv=kv, cond=cond), plain)
        torch.testing.assert_close(decoder(x, memory, modulations=modulations), plain)
        assert not torch.allclose(decoder(x, memory, randn(BATCH, DIM, seed=3)), plain)
    with pytest.raises(ValueError, match="memory"):
        decoder(x, memory, cond, memory_kv=kv)
    with pytest.raises(ValueError, match="cond"):
        decoder(x, memory, cond, modulations=modulations)


def test_adaln_gates_receive_gradient_at_init():
    torch.manual_seed(0)
    block = DecoderBlock(DIM, HEADS, adaln=True).eval()
    init_weights(block)
    x, memory, cond = randn(BATCH, N_ACTIONS, DIM), randn(BATCH, N_MEMORY, DIM, seed=1), randn(BATCH, DIM, seed=2)
    block(x, memory, cond).square().sum().backward()
    gate_rows = torch.cat([block.modulation.bias.grad[2 * DIM : 3 * DIM], block.modulation.bias.grad[5 * DIM :]])
    assert (gate_rows != 0).all()


def test_init_weights_keeps_adaln_initialisation_and_follows_nanogpt():
    decoder = TransformerDecoder(64, n_layers=2, n_heads=HEADS, adaln=True)
    modulation = decoder.blocks[0].modulation
    nn.init.normal_(modulation.weight)
    init_weights(decoder)
    expected_bias = torch.zeros(6 * 64)
    expected_bias[64:128] = expected_bias[256:320] = 1.0
    assert torch.equal(modulation.weight, torch.zeros_like(modulation.weight))
    assert torch.equal(modulation.bias, expected_bias)
    linears = [m for m in decoder.modules() if isinstance(m, nn.Linear) and not isinstance(m, AdaLNModulation)]
    weights = torch.cat([m.weight.flatten() for m in linears])
    assert weights.std().item() == pytest.approx(0.02, rel=0.02) and abs(weights.mean().item()) < 1e-3
    assert all(torch.equal(m.bias, torch.zeros_like(m.bias)) for m in linears)
    norms = [m for m in decoder.modules() if isinstance(m, nn.LayerNorm)]
    assert all(torch.equal(m.weight, torch.ones_like(m.weight)) and not m.bias.any() for m in norms)


def count(module):
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("dim", [32, 768])
def test_parameter_counts(dim):
    layer_norm = 2 * dim
    attention = (dim * dim + dim) + (dim * 2 * dim + 2 * dim) + (dim * dim + dim)  # query, key_value, proj
    mlp = (dim * 4 * dim + 4 * dim) + (4 * dim * dim + dim)
    assert count(EncoderBlock(dim, 4)) == 2 * layer_norm + attention + mlp == 12 * dim**2 + 13 * dim
    assert count(DecoderBlock(dim, 4)) == 3 * layer_norm + 2 * attention + mlp
    assert count(DecoderBlock(dim, 4, adaln=True)) == count(DecoderBlock(dim, 4)) + dim * 6 * dim + 6 * dim
    assert count(MLP(dim)) == mlp


def test_sinusoidal_embedding_closed_form():
    dim, values = 16, torch.tensor([0.0, 0.3, -2.0, 5.0])
    emb = SinusoidalEmbedding(dim)(values)
    half = dim // 2
    frequencies = torch.tensor([10_000.0 ** (-k / (half - 1)) for k in range(half)])
    angles = values[:, None] * frequencies
    torch.testing.assert_close(emb, torch.cat([angles.sin(), angles.cos()], dim=-1))
    assert torch.equal(emb[0], torch.cat([torch.zeros(half), torch.ones(half)]))


def test_dropout_defaults_follow_mdt():
    block = EncoderBlock(DIM, HEADS)
    assert block.attn.attn_dropout == 0.3 and block.attn.resid_dropout.p == 0.1 and block.mlp.dropout.p == 0.05


def test_bad_input_raises():
    with pytest.raises(ValueError, match="divisible"):
        Attention(30, 4)
    with pytest.raises(ValueError, match="mask"):
        Attention(DIM, HEADS)(randn(1, 5, DIM), mask=torch.ones(5, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match="context"):
        Attention(DIM, HEADS)(randn(1, 5, DIM), context=randn(2, 5, DIM))
    x, memory = randn(BATCH, N_ACTIONS, DIM), randn(BATCH, N_MEMORY, DIM)
    with pytest.raises(ValueError, match="cond"):
        make_decoder(adaln=True)(x, memory)
    with pytest.raises(ValueError, match="cond"):
        make_decoder()(x, memory, randn(BATCH, DIM))
    with pytest.raises(ValueError, match="cond"):
        make_decoder(adaln=True)(x, memory, randn(BATCH, 1, DIM))
    with pytest.raises(ValueError, match="even"):
        SinusoidalEmbedding(15)
    with pytest.raises(ValueError, match="per batch element"):
        SinusoidalEmbedding(DIM)(torch.zeros(2, 1))
