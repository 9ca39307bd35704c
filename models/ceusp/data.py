"""Dataset readers (DenseUAV, University-1652), preprocessing and the RAM image cache.

Input contract (shared by training, evaluation, ONNX export and the Rust side):

* decode to 8-bit RGB (:func:`to_rgb8`: 16-bit grayscale scaled by 1/257,
  other modes through PIL ``convert("RGB")``, alpha dropped);
* resize the *whole* image to ``size x size`` (aspect ratio not kept, no crop)
  with PIL ``Image.Resampling.BILINEAR``: a triangle filter whose support grows with the
  downscale factor (antialiased); the Rust side ports Pillow's fixed-point two-pass
  resampling bit for bit (and decodes JPEG with libjpeg, as Pillow does);
* scale to float32 in [0, 1] (``/ 255``), layout NCHW.  Mean/std
  normalisation happens inside the model / ONNX graph.

Training reads images from :class:`ImageCache`, uint8 arrays resized once to
the training size: on this 2-core machine decoding + resizing is the
bottleneck (~155 img/s), the cache serves thousands of images per second.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from tqdm import tqdm

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp"}
RESIZE_FILTER = Image.Resampling.BILINEAR
RESIZE_FILTER_NAME = "PIL Image.Resampling.BILINEAR (antialiased triangle, Pillow's fixed-point two-pass resampling)"
_GPS_LINE = re.compile(r"^(\S+)\s+E(-?[\d.]+)\s+N(-?[\d.]+)(?:\s+(\S+))?\s*$")


@dataclass
class Location:
    """One training class: a place seen by the drone and the satellite."""

    id: str
    drone: list[Path]
    satellite: list[Path]


@dataclass
class CrossViewDataset:
    """A dataset in DenseUAV or University-1652 layout.

    ``gps`` maps folder id -> (lon, lat) and is empty for University-1652,
    which has no coordinates (GDS and SDM are then unavailable).
    """

    root: Path
    layout: str
    train: list[Location]
    query: list[tuple[Path, str]]
    gallery: list[tuple[Path, str]]
    gps: dict[str, tuple[float, float]] = field(default_factory=dict)

    def train_lonlat(self) -> np.ndarray | None:
        """(num_classes, 2) lon/lat of the training classes, or None without GPS."""
        if not self.gps or any(loc.id not in self.gps for loc in self.train):
            return None
        return np.array([self.gps[loc.id] for loc in self.train], dtype=np.float64)


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, sorted by name (deterministic order)."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _class_folders(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise FileNotFoundError(f"missing dataset folder {folder}")
    return sorted(p for p in folder.iterdir() if p.is_dir())


def _flat_split(folder: Path) -> list[tuple[Path, str]]:
    return [(img, d.name) for d in _class_folders(folder) for img in list_images(d)]


def read_gps(path: Path) -> dict[str, tuple[float, float]]:
    """Parse DenseUAV's ``<path> E<lon> N<lat> <height>`` lines, keyed by folder id.

    DenseUAV's evaluation code keys coordinates by the image's parent folder
    name and reads column 1 as longitude, column 2 as latitude; all images of
    a folder share one position, so the last line for a folder wins.
    """
    gps: dict[str, tuple[float, float]] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        match = _GPS_LINE.match(line.strip())
        if match is None:
            raise ValueError(f"{path}:{number}: not '<path> E<lon> N<lat> <height>': {line!r}")
        folder = Path(match.group(1).replace("\\", "/")).parent.name
        gps[folder] = (float(match.group(2)), float(match.group(3)))
    return gps


def load_dataset(root: str | Path, direction: str = "drone2sat") -> CrossViewDataset:
    """Read a DenseUAV or University-1652 tree (detected from its files).

    ``direction`` picks the test protocol: ``drone2sat`` (query drone, gallery
    satellite: the self-positioning task) or ``sat2drone`` (University-1652's
    drone-navigation task; DenseUAV has no drone gallery).
    """
    root = Path(root)
    train = []
    for folder in _class_folders(root / "train" / "satellite"):
        drone_dir = root / "train" / "drone" / folder.name
        drone = list_images(drone_dir) if drone_dir.is_dir() else []
        satellite = list_images(folder)
        if drone and satellite:
            train.append(Location(folder.name, drone, satellite))
    if not train:
        raise ValueError(f"{root}: no training location has both drone and satellite images")
    gps_file = root / "Dense_GPS_ALL.txt"
    if gps_file.is_file():
        layout, gps = "denseuav", read_gps(gps_file)
    else:
        layout, gps = "university1652", {}
    if direction == "drone2sat":
        query, gallery = _flat_split(root / "test" / "query_drone"), _flat_split(root / "test" / "gallery_satellite")
    elif direction == "sat2drone":
        query, gallery = _flat_split(root / "test" / "query_satellite"), _flat_split(root / "test" / "gallery_drone")
    else:
        raise ValueError(f"unknown direction {direction!r}")
    return CrossViewDataset(root, layout, train, query, gallery, gps)


def to_rgb8(img: Image.Image) -> Image.Image:
    """8-bit RGB. 16-bit grayscale is scaled by 1/257 with rounding (as the Rust
    ``image`` crate does; PIL's own ``convert`` would clip it); everything else
    (grayscale, palette, alpha) goes through PIL's ``convert("RGB")``."""
    if img.mode.startswith("I;16") or img.mode == "I":
        wide = np.asarray(img, dtype=np.int64)
        gray = ((np.clip(wide, 0, 65535) + 128) // 257).astype(np.uint8)
        return Image.fromarray(np.repeat(gray[..., None], 3, axis=2), "RGB")
    return img.convert("RGB")


def load_image(path: Path, size: int) -> np.ndarray:
    """Decode + resize one image per the input contract -> (size, size, 3) uint8."""
    with Image.open(path) as img:
        rgb = to_rgb8(img)
    if rgb.size != (size, size):
        rgb = rgb.resize((size, size), RESIZE_FILTER)
    return np.asarray(rgb, dtype=np.uint8)


def to_float_nchw(batch: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float32 in [0, 1]."""
    tensor = torch.from_numpy(batch) if isinstance(batch, np.ndarray) else batch
    return tensor.permute(0, 3, 1, 2).float().div_(255.0)


class ImageCache:
    """All images of a split, pre-resized to one size, as one uint8 array in RAM.

    With ``cache_file`` the array is stored as ``.npy`` next to a list of the
    source paths, so resuming or re-evaluating skips the decode; a cache whose
    path list or size differs is rebuilt.
    """

    def __init__(self, paths: list[Path], size: int, cache_file: Path | None = None, progress: bool = True) -> None:
        self.paths = list(paths)
        self.size = size
        self.index = {p: i for i, p in enumerate(self.paths)}
        key = hashlib.sha256(("\n".join(map(str, self.paths)) + f"\n{size}").encode()).hexdigest()[:16]
        if cache_file is not None and cache_file.is_file() and cache_file.with_suffix(".key").is_file():
            if cache_file.with_suffix(".key").read_text() == key:
                self.array = np.load(cache_file, mmap_mode=None)
                return
        self.array = np.empty((len(self.paths), size, size, 3), dtype=np.uint8)
        for i, p in enumerate(tqdm(self.paths, desc=f"cache {size}px", disable=not progress, unit="img")):
            self.array[i] = load_image(p, size)
        if cache_file is not None:
            cache_file.parent.mkdir(parents=True, exist_ok=True)
            np.save(cache_file, self.array)
            cache_file.with_suffix(".key").write_text(key)

    def get(self, paths: list[Path]) -> np.ndarray:
        return self.array[[self.index[p] for p in paths]]


def augment(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """Random pad-and-crop (zero padding, as DenseUAV's Pad + RandomCrop) and horizontal flip.

    ``images`` is (N, 3, S, S) float; each sample gets its own offset and flip.
    """
    n, _, s, _ = images.shape
    if pad > 0:
        padded = F.pad(images, (pad, pad, pad, pad))
        offsets = torch.randint(0, 2 * pad + 1, (n, 2), generator=generator)
        images = torch.stack([padded[i, :, y : y + s, x : x + s] for i, (y, x) in enumerate(offsets.tolist())])
    flip = torch.rand(n, generator=generator) < 0.5
    images[flip] = images[flip].flip(-1)
    return images
