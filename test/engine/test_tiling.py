"""Tile plans cover every pixel and blend back exactly."""

import pytest
import torch

from orstereo_ros.engine.tiling import InputPadder, TilePlan, tile_starts
from orstereo_ros.errors import ConfigError


@pytest.mark.parametrize('size,patch,overlap', [(1000, 256, 32), (256, 256, 32), (300, 64, 0),
                                                (513, 512, 32)])
def test_tile_starts_cover_the_axis_with_at_least_the_overlap(size, patch, overlap):
    starts = tile_starts(size, patch, overlap)
    assert starts[0] == 0 and starts[-1] + patch == size
    for a, b in zip(starts, starts[1:], strict=False):
        assert a + patch - b >= overlap


@pytest.mark.parametrize('taper', [True, False])
def test_split_then_blend_reproduces_a_smooth_field_exactly(taper):
    h, w = 150, 410
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float32),
                            torch.arange(w, dtype=torch.float32), indexing='ij')
    field = (3.0 * xx + 0.5 * yy + 10.0 * torch.sin(xx / 40.0))[None, None]
    plan = TilePlan(h, w, patch=128, overlap=32, taper=taper)
    blender = plan.blender(1)
    idx = list(range(len(plan)))
    blender.add(plan.split(field, idx), idx)
    assert torch.allclose(blender.result(), field, atol=1e-4)
    # every pixel is covered by at least one tile
    assert bool((blender.norm[..., :h, :w] > 0).all())


def test_images_smaller_than_a_patch_are_padded_and_cropped_back():
    plan = TilePlan(40, 50, patch=64, overlap=16)
    assert len(plan) == 1
    x = torch.rand(1, 2, 40, 50)
    tiles = plan.split(x)
    assert tiles.shape == (1, 2, 64, 64)
    b = plan.blender(2)
    b.add(tiles, [0])
    assert torch.allclose(b.result(), x)


def test_overlap_larger_than_half_a_patch_is_rejected():
    with pytest.raises(ConfigError, match='overlap'):
        TilePlan(100, 100, patch=64, overlap=40)


def test_input_padder_pads_to_multiples_and_unpads():
    p = InputPadder(70, 100, 32)
    x = torch.rand(1, 3, 70, 100)
    padded = p.pad(x)
    assert padded.shape[-2:] == (96, 128)
    assert torch.equal(p.unpad(padded), x)


def test_blending_with_a_fill_counts_the_missing_tiles_as_tiles_of_the_fill():
    torch.manual_seed(0)
    h, w = 150, 410
    plan = TilePlan(h, w, patch=128, overlap=32)
    fill = torch.rand(1, 1, h, w)
    tiles = torch.rand(len(plan), 1, 128, 128) + 2.0
    added = [1, 2, 7]
    rest = [i for i in range(len(plan)) if i not in added]
    blender, reference = plan.blender(1), plan.blender(1)
    blender.add(tiles[added], added)
    reference.add(tiles[added], added)
    reference.add(plan.split(fill, rest), rest)
    out = blender.result(fill=fill)
    assert torch.allclose(out, reference.result(), atol=1e-5)
    untouched = blender.norm[..., :h, :w] == 0
    assert bool(untouched.any()) and torch.equal(out[untouched], fill[untouched])


def test_blending_with_a_fill_over_the_added_tiles_only_is_the_whole_image_formula():
    torch.manual_seed(1)
    h, w = 300, 410
    plan = TilePlan(h, w, patch=128, overlap=32)
    fill = torch.rand(1, 2, h, w)
    added = [0, 3, 4, 9]
    blender = plan.blender(2)
    blender.add(torch.rand(len(added), 2, 128, 128) + 2.0, added)
    total = plan.coverage()
    rest = (total - blender.norm).clamp_min(0.0)
    want = torch.where(blender.norm > 0, (blender.sum + fill * rest) / total, fill)
    torch.testing.assert_close(blender.result(fill=fill), want, atol=0, rtol=0)
