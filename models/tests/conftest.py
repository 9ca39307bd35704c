"""Shared fixtures: a tiny DenseUAV-layout dataset written at test time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

torch.set_num_threads(2)

HEIGHTS = ("H80", "H90", "H100")
TRAIN_LOCATIONS = 8
TEST_LOCATIONS = 4
IMAGE_SIDE = 96


def _scene(rng: np.random.Generator) -> np.ndarray:
    """A location's 'ground': a coarse random colour layout, smooth enough to survive resizing."""
    coarse = rng.integers(0, 256, (6, 6, 3), dtype=np.uint8)
    return np.asarray(Image.fromarray(coarse).resize((2 * IMAGE_SIDE, 2 * IMAGE_SIDE), Image.Resampling.BILINEAR))


def _crop(scene: np.ndarray, side: int) -> Image.Image:
    c = scene.shape[0] // 2
    return Image.fromarray(scene[c - side // 2 : c + side // 2, c - side // 2 : c + side // 2]).resize(
        (IMAGE_SIDE, IMAGE_SIDE), Image.Resampling.BILINEAR
    )


def write_denseuav(root: Path, seed: int = 0) -> Path:
    """Write train (drone + satellite), test (query_drone, gallery_satellite) and Dense_GPS_ALL.txt.

    Drone views are noisy, slightly brighter crops of the location's scene;
    satellite views are clean crops at three scales, '_old' ones darker. The
    gallery holds train + test locations, as DenseUAV's protocol does.
    """
    rng = np.random.default_rng(seed)
    gps_lines = []
    n = TRAIN_LOCATIONS + TEST_LOCATIONS
    for i in range(n):
        loc_id = f"{i:06d}"
        split = "train" if i < TRAIN_LOCATIONS else "test"
        scene = _scene(rng)
        lon, lat = 120.38 + 0.0003 * (i % 4), 30.32 + 0.0003 * (i // 4)
        drone_dir = root / split / ("drone" if split == "train" else "query_drone") / loc_id
        drone_dir.mkdir(parents=True)
        for h, side in zip(HEIGHTS, (120, 140, 160)):
            img = np.asarray(_crop(scene, side), dtype=np.float32) * 1.1 + rng.normal(0, 8, (IMAGE_SIDE, IMAGE_SIDE, 3))
            Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(drone_dir / f"{h}.JPG", quality=90)
            gps_lines.append(f"{split}/{drone_dir.parent.name}/{loc_id}/{h}.JPG E{lon:.8f} N{lat:.8f} {h[1:]}")
        sat_dirs = [root / "train" / "satellite" / loc_id] if split == "train" else []
        sat_dirs.append(root / "test" / "gallery_satellite" / loc_id)
        for sat_dir in sat_dirs:
            sat_dir.mkdir(parents=True)
            for h, side in zip(HEIGHTS, (128, 152, 176)):
                img = _crop(scene, side)
                img.save(sat_dir / f"{h}.tif")
                Image.fromarray((np.asarray(img) * 0.8).astype(np.uint8)).save(sat_dir / f"{h}_old.tif")
                gps_lines.append(f"{sat_dir.relative_to(root)}/{h}.tif E{lon:.8f} N{lat:.8f} {h[1:]}")
    (root / "Dense_GPS_ALL.txt").write_text("\n".join(gps_lines) + "\n")
    return root


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_denseuav(tmp_path_factory.mktemp("denseuav"))
