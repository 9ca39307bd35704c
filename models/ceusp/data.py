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
from PIL import Image, ImageOps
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


def load_training_worlds(roots: list[Path]) -> CrossViewDataset:
    """Several datasets as one training set: every root's training locations, each a class.

    Sim variety: worlds rendered in different appearance styles train one model. Folder ids
    are prefixed with the root's index (``w0_000123``) so classes never merge across roots,
    and so are the GPS keys (render the worlds at different ``--origin``s, or GDS treats
    places of different worlds as neighbours). One root is returned unchanged. The test
    split is the first root's; GPS (and so GDS) is kept only when every root has it.
    """
    if not roots:
        raise ValueError("no dataset root given")
    sets = [load_dataset(r) for r in roots]
    if len(sets) == 1:
        return sets[0]
    train: list[Location] = []
    gps: dict[str, tuple[float, float]] = {}
    for i, ds in enumerate(sets):
        train += [Location(f"w{i}_{loc.id}", loc.drone, loc.satellite) for loc in ds.train]
        gps.update({f"w{i}_{k}": v for k, v in ds.gps.items()})
    layouts = {ds.layout for ds in sets}
    layout = "denseuav" if layouts == {"denseuav"} else "university1652"
    first = sets[0]
    return CrossViewDataset(first.root, layout, train, first.query, first.gallery, gps if layout == "denseuav" else {})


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
        rgb = to_rgb8(ImageOps.exif_transpose(img))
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


@dataclass
class ViewAugment:
    """Augmentation strength for training that has to transfer off the sim.

    Drone views: rotation (the residual yaw after rectification; 180 for any heading),
    scale, shift, colour/season, haze, blur, noise, JPEG and random erasing. Satellite
    views: vintage colour jitter only. Every draw comes from ``generator``.
    """

    rotate_deg: float = 15.0
    scale: float = 0.2
    shift: float = 0.06
    colour: float = 0.3
    haze: float = 0.25
    blur_p: float = 0.3
    noise: float = 0.03
    jpeg_p: float = 0.2
    erase_p: float = 0.3
    satellite_colour: float = 0.15

    def drone(self, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        images = geometric(images, self.rotate_deg, self.scale, self.shift, generator)
        images = photometric(images, self.colour, self.haze, generator)
        images = blur(images, self.blur_p, generator)
        if self.noise > 0:
            sigma = torch.rand(len(images), 1, 1, 1, generator=generator) * self.noise
            images = images + sigma * torch.randn(images.shape, generator=generator)
        images = jpeg(images.clamp(0, 1), self.jpeg_p, generator)
        return erase(images, self.erase_p, generator)

    def satellite(self, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        return photometric(images, self.satellite_colour, 0.0, generator).clamp(0, 1)


def _uniform(n: int, low: float, high: float, generator: torch.Generator) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=generator)


def geometric(images: torch.Tensor, rotate_deg: float, scale: float, shift: float, generator: torch.Generator) -> torch.Tensor:
    """Per-sample rotation about the centre, isotropic scale and shift (bilinear, zero fill)."""
    n = len(images)
    angle = torch.deg2rad(_uniform(n, -rotate_deg, rotate_deg, generator))
    s = _uniform(n, 1 - scale, 1 + scale, generator)
    t = _uniform(2 * n, -2 * shift, 2 * shift, generator).view(n, 2)  # grid units span 2
    cos, sin = torch.cos(angle) / s, torch.sin(angle) / s
    theta = torch.stack([torch.stack([cos, -sin, t[:, 0]], 1), torch.stack([sin, cos, t[:, 1]], 1)], 1)
    grid = F.affine_grid(theta, list(images.shape), align_corners=False)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def photometric(images: torch.Tensor, strength: float, haze: float, generator: torch.Generator) -> torch.Tensor:
    """Brightness, contrast, saturation and per-channel gain (season, sensor), then haze."""
    n = len(images)
    if strength > 0:
        shape = (n, 1, 1, 1)
        bright = _uniform(n, 1 - strength, 1 + strength, generator).view(shape)
        contrast = _uniform(n, 1 - strength, 1 + strength, generator).view(shape)
        saturation = _uniform(n, 1 - strength, 1 + strength, generator).view(shape)
        gain = _uniform(3 * n, 1 - strength / 3, 1 + strength / 3, generator).view(n, 3, 1, 1)
        grey = images.mean(dim=1, keepdim=True)
        images = grey + saturation * (images - grey)
        mean = images.mean(dim=(1, 2, 3), keepdim=True)
        images = (mean + contrast * (images - mean)) * bright * gain
    if haze > 0:
        amount = _uniform(n, 0, haze, generator).view(n, 1, 1, 1)
        tint = _uniform(3 * n, 0.75, 0.95, generator).view(n, 3, 1, 1)
        images = images * (1 - amount) + tint * amount
    return images


def blur(images: torch.Tensor, p: float, generator: torch.Generator) -> torch.Tensor:
    """Gaussian blur (sigma 0.5-1.5 px, one per image) on a random share ``p`` of the batch."""
    n, c, h, w = images.shape
    pick = (torch.rand(n, generator=generator) < p).nonzero().flatten()
    if len(pick) == 0:
        return images
    sigma = 0.5 + torch.rand(len(pick), generator=generator)
    radius = 3
    x = torch.arange(-radius, radius + 1, dtype=torch.float32)
    k = torch.exp(-0.5 * (x[None, :] / sigma[:, None]) ** 2)
    k = (k / k.sum(1, keepdim=True)).repeat_interleave(c, 0).to(images.dtype)  # (len*c, 7)
    sub = images[pick].reshape(1, len(pick) * c, h, w)
    sub = F.conv2d(F.pad(sub, (radius, radius, 0, 0), mode="replicate"), k.view(-1, 1, 1, 2 * radius + 1), groups=len(k))
    sub = F.conv2d(F.pad(sub, (0, 0, radius, radius), mode="replicate"), k.view(-1, 1, 2 * radius + 1, 1), groups=len(k))
    out = images.clone()
    out[pick] = sub.view(len(pick), c, h, w)
    return out


def jpeg(images: torch.Tensor, p: float, generator: torch.Generator) -> torch.Tensor:
    """JPEG round trip at quality 30-90 (libjpeg, as the drone's encoder) on a share ``p``."""
    from torchvision.io import decode_jpeg, encode_jpeg

    pick = torch.rand(len(images), generator=generator) < p
    if not pick.any():
        return images
    out = images.clone()
    for i in pick.nonzero().flatten().tolist():
        quality = int(30 + 60 * float(torch.rand(1, generator=generator)))
        data = encode_jpeg((images[i] * 255).round().to(torch.uint8), quality=quality)
        out[i] = decode_jpeg(data).to(images.dtype) / 255
    return out


def erase(images: torch.Tensor, p: float, generator: torch.Generator) -> torch.Tensor:
    """Random erasing: one rectangle of 2-20 % of the image set to its mean, on a share ``p``."""
    n, _, h, w = images.shape
    pick = torch.rand(n, generator=generator) < p
    out = images.clone() if pick.any() else images
    for i in pick.nonzero().flatten().tolist():
        area = (0.02 + 0.18 * float(torch.rand(1, generator=generator))) * h * w
        aspect = float(torch.exp(_uniform(1, -1.0, 1.0, generator)))
        eh, ew = min(h, max(1, round((area * aspect) ** 0.5))), min(w, max(1, round((area / aspect) ** 0.5)))
        y = int(torch.randint(0, h - eh + 1, (1,), generator=generator))
        x = int(torch.randint(0, w - ew + 1, (1,), generator=generator))
        out[i, :, y : y + eh, x : x + ew] = images[i].mean()
    return out
