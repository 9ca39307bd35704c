"""Readers: DenseUAV and University-1652 layouts, GPS parsing, the image cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ceusp.data import ImageCache, load_dataset, load_image, load_training_worlds, read_gps

from conftest import write_denseuav


def test_denseuav_layout(tiny_dataset: Path) -> None:
    ds = load_dataset(tiny_dataset)
    assert ds.layout == "denseuav" and len(ds.train) == 8
    loc = ds.train[0]
    assert [p.name for p in loc.drone] == ["H100.JPG", "H80.JPG", "H90.JPG"]
    assert len(loc.satellite) == 6 and any(p.name == "H80_old.tif" for p in loc.satellite)
    assert len(ds.query) == 12 and len(ds.gallery) == 72  # gallery = train + test locations
    lonlat = ds.train_lonlat()
    assert lonlat.shape == (8, 2) and 120 < lonlat[0, 0] < 121 and 30 < lonlat[0, 1] < 31


def test_training_worlds_are_one_set_of_distinct_classes(tiny_dataset: Path, tmp_path: Path) -> None:
    other = write_denseuav(tmp_path / "world1", seed=1)
    assert load_training_worlds([tiny_dataset]) == load_dataset(tiny_dataset)
    both = load_training_worlds([tiny_dataset, other])
    assert len(both.train) == 16 and len({loc.id for loc in both.train}) == 16
    assert both.train[0].id == "w0_000000" and both.train[8].id == "w1_000000"
    assert both.train[8].drone == load_dataset(other).train[0].drone
    assert both.layout == "denseuav" and both.train_lonlat().shape == (16, 2)
    assert both.query == load_dataset(tiny_dataset).query  # the test split is the first world's
    (other / "Dense_GPS_ALL.txt").unlink()  # one world without GPS: no GDS for the set
    mixed = load_training_worlds([tiny_dataset, other])
    assert mixed.layout == "university1652" and mixed.train_lonlat() is None
    with pytest.raises(ValueError, match="no dataset root"):
        load_training_worlds([])


def test_gps_columns_and_keys(tmp_path: Path) -> None:
    f = tmp_path / "gps.txt"
    f.write_text("train/drone/000007/H80.JPG E120.387 N30.324 80\n\ntest/gallery_satellite/000009/H90.tif E-1.5 N-0.25 90\n")
    assert read_gps(f) == {"000007": (120.387, 30.324), "000009": (-1.5, -0.25)}
    f.write_text("train/drone/000007/H80.JPG 120.387 30.324\n")
    with pytest.raises(ValueError, match="gps.txt:1"):
        read_gps(f)


def test_university1652_layout(tmp_path: Path) -> None:
    img = Image.fromarray(np.full((40, 30, 3), 90, np.uint8))
    for split, view, ids in [("train", "drone", "12"), ("train", "satellite", "12"), ("test", "query_drone", "3"),
                             ("test", "gallery_satellite", "34"), ("test", "query_satellite", "3"),
                             ("test", "gallery_drone", "3")]:
        for i in ids:
            d = tmp_path / split / view / f"{i:0>4}"
            d.mkdir(parents=True)
            for k in range(2 if "drone" in view else 1):
                img.save(d / f"image-{k:02}.jpeg")
    ds = load_dataset(tmp_path)
    assert ds.layout == "university1652" and ds.gps == {} and ds.train_lonlat() is None
    assert [loc.id for loc in ds.train] == ["0001", "0002"]
    assert [i for _, i in ds.gallery] == ["0003", "0004"]
    nav = load_dataset(tmp_path, direction="sat2drone")
    assert len(nav.query) == 1 and len(nav.gallery) == 2


def test_resize_is_whole_image_bilinear(tmp_path: Path) -> None:
    rgba = Image.fromarray(np.random.default_rng(0).integers(0, 256, (50, 80, 4), dtype=np.uint8), "RGBA")
    rgba.save(tmp_path / "a.png")
    got = load_image(tmp_path / "a.png", 32)
    want = np.asarray(rgba.convert("RGB").resize((32, 32), Image.Resampling.BILINEAR))
    assert got.shape == (32, 32, 3) and got.dtype == np.uint8 and np.array_equal(got, want)


def test_16_bit_grayscale_is_scaled_not_clipped(tmp_path: Path) -> None:
    wide = np.array([[0, 257, 32896, 65535]], dtype=np.uint16)
    Image.fromarray(wide).save(tmp_path / "g16.png")
    got = load_image(tmp_path / "g16.png", 4)  # 1x4 -> 4x4: the width is kept, rows repeat
    assert got.shape == (4, 4, 3) and (got == got[:1, :, :1]).all()
    assert list(got[0, :, 0]) == [0, 1, 128, 255]  # PIL's convert("RGB") would give [0, 255, 255, 255]


def test_image_cache_persists_and_invalidates(tiny_dataset: Path, tmp_path: Path, monkeypatch) -> None:
    import ceusp.data

    paths = load_dataset(tiny_dataset).train[0].satellite
    first = ImageCache(paths, 32, tmp_path / "c.npy", progress=False)
    with monkeypatch.context() as m:  # same paths and size: read back from disk, nothing decoded
        m.setattr(ceusp.data, "load_image", lambda *_: pytest.fail("cache was not reused"))
        again = ImageCache(paths, 32, tmp_path / "c.npy", progress=False)
    assert np.array_equal(first.array, again.array)
    other = ImageCache(paths[:2], 32, tmp_path / "c.npy", progress=False)  # another path list: rebuilt
    assert other.array.shape == (2, 32, 32, 3)
    assert np.array_equal(other.get([paths[1]]), first.get([paths[1]]))
