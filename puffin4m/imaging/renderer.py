"""Anti-aliased rendering of pinhole views from an equirectangular panorama.

A panorama is decoded once and turned into a *latitude-compensated Gaussian pyramid*, then any
number of views sample it:

- Level m + 1 is level m averaged 2x2, then smoothed on the coarse grid by the half-band kernel
  [-1 0 9 16 9 0 -1]/32 (wrapping at the seam and continuing across the poles), so every level
  is itself an equirectangular image with the pixel-centre convention of `camera`. The half-band
  kernel removes the top of each level's band as [1 2 1]/4 would, but keeps more of the band
  below it (0.72 against 0.65 of a component at 0.2 cycle per pixel, 0.16 against 0.25 at 1/3).
- Equirectangular rows stretch by 1/cos(latitude): a footprint that is round on the sphere is
  1/cos(lat) times wider than tall in the panorama. Each level's rows are therefore blurred
  horizontally (wrapping at the seam) by the extra width that makes its filter round on the sphere,
  sigma_h^2 = sigma_v^2 (1/cos^2 - 1). Near the poles whole rows average out, as they should.
- Each output pixel's footprint on the sphere is the square root of the solid angle its pinhole
  pixel subtends, 1 / (f |d_c|^1.5) radians (the geometric mean of its tangential extent
  1 / (f |d_c|) and its radial extent 1 / (f |d_c|^2); through a lens, as the distortion scales
  them: `Camera.footprint_log2`); it picks a continuous pyramid level per pixel, a little finer
  than the footprint (`sharpened_level`), and the two nearest levels are sampled bilinearly
  (wrapping at the seam, interpolating across the poles) and blended; a view whose pixels all
  lie on one level (a magnified view, on level 0) takes one lookup per pixel.

A level's filter is about as wide as a Gaussian of standard deviation 0.85-0.95 of its pixel
(the same half-amplitude frequency, bilinear lookup included), wider than the box a sensor pixel
integrates (0.29 of the footprint: the supersampled reference `supersampled_view`). Sampling
finer levels trades that blur against aliasing (`OFFSET_KNOTS`): 0.15 of a level for footprints
up to one panorama pixel, rising to 0.55 just below two pixels, where views blend level 0 and
level 1 (narrow views: the sharper, the closer to the reference); 0.25 at two pixels, where level
0, which is not prefiltered, would leak 2- and 3-pixel checkerboards; rising to 0.5 at four
pixels and beyond, between Gaussian levels. Level 0's latitude compensation is only as wide as its
bilinear lookup, too narrow for stretched rows, so the offset falls to POLE_OFFSET (0.15) between
30 and 45 degrees of latitude (SHARP_LATITUDES), or 1-pixel stripes near a pole would leak. The
checkerboards and the stripes stay flat (pixel std < 8 of 255; bilinear: 99).
So the filter of every output pixel follows its footprint: no aliasing on fine texture, little
blur on coarse texture, no seam, no pole artefact.
"""

from __future__ import annotations

import cv2
import numpy as np

from puffin4m.geometry.camera import Camera, equirect_row_latitude

PYRAMID_ALIGN = 64  # panorama widths are resampled once to a multiple of this (exact levels)
# sharpened_level: (footprint level, offset) knots, the offset interpolated linearly between them
OFFSET_KNOTS = ([0.0, 0.5, 0.85, 1.0, 2.0], [0.15, 0.4, 0.55, 0.25, 0.5])
POLE_OFFSET, SHARP_LATITUDES = 0.15, (30.0, 45.0)
_BOX_ROWS = 128  # render_view: a level is sampled over boxes at most this tall (_covering_boxes)
_OFFSET_GRID = 8  # footprint_level: the offset is computed every this many pixels
REFERENCE_SAMPLES = 8  # supersampled_view: 8 x 8 lookups per pixel
# half-band smoothing on the coarse grid: flatter passband and lower stopband than [1 2 1]/4, whose
# variance it is given (the two have the same half-amplitude frequency, 1/4 cycle per pixel)
_KERNEL = np.array([-1.0, 0.0, 9.0, 16.0, 9.0, 0.0, -1.0], np.float32) / 32.0
_STEP_VARIANCE = 1.0 / 16.0 + 1.0 / 2.0  # 2x2 box + _KERNEL, in units of the coarser level
_BILINEAR_VARIANCE = 1.0 / 6.0  # mean variance of bilinear interpolation, in level px^2
_BAND_ROWS = 256  # output rows per downsampling band: bounds temporary memory
_BLOCK_ROWS = 32  # latitude compensation is done lazily in blocks of this many rows
_FFT_SIGMA = 8.0  # rows blurred wider than this (px) use an exact circular FFT blur
_SIGMA_STEP = 2.0**0.25  # rows whose blur differs by less than this ratio share one filter
_MIN_SIGMA = 0.4  # narrower row blurs are below the blur of a bilinear lookup itself (0.41 px)
_SKIP = -(10**6)  # group code of rows left alone
_MIN_SHIFT = 0.01  # rows whose centroid is off by less (in pixels) are not recentred


def _cast(values: np.ndarray, dtype) -> np.ndarray:
    """Float results back to the image dtype, rounding and saturating integer types."""
    if np.issubdtype(dtype, np.integer):
        return np.clip(np.rint(values), 0, np.iinfo(dtype).max).astype(dtype)
    return values.astype(dtype)


def _vertical_sigma(level: int) -> float:
    """Effective vertical filter sigma of pyramid level m (in level-m pixels), bilinear included."""
    variance = 0.0
    for _ in range(level):
        variance = variance / 4.0 + _STEP_VARIANCE
    return float(np.sqrt(variance + _BILINEAR_VARIANCE))


def across_pole_rows(image: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Rows of an equirectangular image by index, where indices past a pole continue on the far
    side of it: row -1 - k is row k seen across the north pole (rolled by half the width)."""
    height, width = image.shape[:2]
    rows = np.asarray(rows)
    north, south = rows < 0, rows >= height
    source = np.where(north, -1 - rows, np.where(south, 2 * height - 1 - rows, rows))
    out = image[source]
    flipped = north | south
    if flipped.any():
        out[flipped] = np.roll(out[flipped], width // 2, axis=1)
    return out


def _smooth_wrapped(image: np.ndarray) -> np.ndarray:
    """Separable _KERNEL blur that wraps at the seam and continues across the poles.

    The interior is filtered in one call; only the border within the kernel radius, whose
    neighbours lie across the seam or a pole, is recomputed from small padded strips (no
    full-size padded copy).
    """
    height, width = image.shape[:2]
    r = len(_KERNEL) // 2
    blur = lambda a: cv2.sepFilter2D(a, -1, _KERNEL, _KERNEL).reshape(a.shape)
    out = blur(image)
    beyond = across_pole_rows(image, np.r_[-r:0, height : height + r])
    for rows, target in (
        (np.concatenate([beyond[:r], image[: 2 * r]]), slice(0, r)),
        (np.concatenate([image[-2 * r :], beyond[r:]]), slice(height - r, height)),
    ):
        rows = np.concatenate([rows[:, -r:], rows, rows[:, :r]], axis=1)
        out[target] = blur(rows)[r : 2 * r, r:-r]
    columns = np.concatenate([np.arange(width - 2 * r, width), np.arange(2 * r)])
    strip = np.concatenate([beyond[:r, columns], image[:, columns], beyond[r:, columns]])
    strip = blur(strip)[r:-r]
    out[:, width - r :], out[:, :r] = strip[:, r : 2 * r], strip[:, 2 * r : 3 * r]
    return out


def _downsample(image: np.ndarray) -> np.ndarray:
    """The next pyramid level: 2x2 area average, then a small binomial on the coarse grid.

    Level pixel j is centred at level-0 coordinate (j + 0.5) 2^m - 0.5, the pixel-centre
    convention of `camera`, so every level is itself an equirectangular image.
    """
    height, width = image.shape[:2]
    # bilinear at exactly half size samples between pixel pairs: the 2x2 mean, as INTER_AREA
    # gives (bit-identical here), at a quarter of its cost
    half = cv2.resize(image, (width // 2, height // 2), interpolation=cv2.INTER_LINEAR)
    return _smooth_wrapped(half.reshape((height // 2, width // 2) + image.shape[2:]))


def _row_sigmas(level: int, rows: int) -> np.ndarray:
    """Horizontal blur per row of level m that makes its filter isotropic on the sphere."""
    lat = equirect_row_latitude(np.arange(rows), rows)
    return _vertical_sigma(level) * np.abs(np.tan(lat))


def _wrap_blur_rows(band: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur along rows with a circular (seam-wrapping) boundary.

    The band is filtered in one call; only the columns within a kernel radius of the seam are
    recomputed, from a small strip of both ends (no full-size padded copy).
    """
    radius = int(np.ceil(3.0 * sigma))
    blur = lambda a: cv2.GaussianBlur(a, (2 * radius + 1, 1), sigmaX=sigma, sigmaY=0).reshape(
        a.shape
    )
    out = blur(band)
    seam = blur(np.concatenate([band[:, -2 * radius :], band[:, : 2 * radius]], axis=1))
    out[:, -radius:], out[:, :radius] = (
        seam[:, radius : 2 * radius],
        seam[:, 2 * radius : 3 * radius],
    )
    return out


def _fft_blur_rows(band: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """Exact circular Gaussian blur of each row with its own sigma (for very wide kernels),
    by OpenCV's row-wise DFT of each channel."""
    rows, width = band.shape[:2]
    freq = np.minimum(np.arange(width), width - np.arange(width)) / width  # per DFT bin
    transfer = np.exp(-2.0 * (np.pi * freq[None, :] * sigmas[:, None]) ** 2).astype(np.float32)
    channels = band.reshape(rows, width, -1)
    out = np.empty(channels.shape, np.float32)
    for c in range(channels.shape[2]):
        spectrum = cv2.dft(
            np.ascontiguousarray(channels[..., c], np.float32),
            flags=cv2.DFT_ROWS | cv2.DFT_COMPLEX_OUTPUT,
        )
        spectrum *= transfer[..., None]
        out[..., c] = cv2.idft(spectrum, flags=cv2.DFT_ROWS | cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
    return _cast(out.reshape(band.shape), band.dtype)


def _recentre_rows(image: np.ndarray, level: int, rows: np.ndarray) -> None:
    """Move the filter centroid of the given rows back onto each row's latitude, in place.

    Averaging along a row averages along a small circle, whose centroid lies poleward of it: a
    wrapped Gaussian of angular sigma s shrinks the horizontal part of the mean direction by
    exp(-s^2 / 2). Each row is replaced by the filtered image sampled (linearly between rows)
    where that apparent latitude equals the row's own; only rows next to the poles move.
    """
    source = _centroid_sources(level, image.shape[:2])[rows]
    below = np.floor(source).astype(int)
    frac = (source - below).reshape((-1,) + (1,) * (image.ndim - 1))
    rows_a = image[below].astype(np.float32)
    rows_b = image[np.minimum(below + 1, image.shape[0] - 1)].astype(np.float32)
    image[rows] = _cast(rows_a + frac * (rows_b - rows_a), image.dtype)


def _centroid_sources(level: int, shape: tuple[int, int]) -> np.ndarray:
    """Fractional row, per row, whose filtered centroid lies at that row's latitude."""
    rows, width = shape
    lat = equirect_row_latitude(np.arange(rows), rows)
    angular_sigma = _vertical_sigma(level) / np.maximum(np.cos(lat), 1e-12) * (2.0 * np.pi / width)
    apparent = np.arctan2(np.sin(lat), np.exp(-0.5 * angular_sigma**2) * np.cos(lat))
    # apparent latitude decreases monotonically with the row index: invert it by interpolation
    return np.interp(-lat, -apparent, np.arange(rows, dtype=float))


def _blur_rows(image: np.ndarray, level: int, start: int, stop: int) -> None:
    """Blur rows [start, stop) of a pyramid level in place by their latitude-dependent width."""
    sigmas = _row_sigmas(level, image.shape[0])[start:stop]
    band = image[start:stop]
    wide = sigmas >= min(_FFT_SIGMA, image.shape[1] / 8.0)
    if wide.any():
        band[wide] = _fft_blur_rows(band[wide], sigmas[wide])
    # Group consecutive rows whose sigma rounds to the same step: one filter call per group.
    skip = (sigmas < _MIN_SIGMA) | wide
    steps = np.round(np.log(np.maximum(sigmas, _MIN_SIGMA)) / np.log(_SIGMA_STEP)).astype(int)
    steps[skip] = _SKIP
    starts = np.flatnonzero(np.diff(steps, prepend=_SKIP - 1))
    for first, last in zip(starts, np.append(starts[1:], len(steps))):
        if steps[first] != _SKIP:
            band[first:last] = _wrap_blur_rows(band[first:last], _SIGMA_STEP ** steps[first])


def _aligned_size(width: int) -> tuple[int, int]:
    width = max(PYRAMID_ALIGN, int(round(width / PYRAMID_ALIGN)) * PYRAMID_ALIGN)
    return width, width // 2


class Pyramid:
    """Latitude-compensated Gaussian pyramid of one panorama.

    Accepts (H, W, C) uint8 or float32 images with C in 1..4 (e.g. RGB, or RGB + validity alpha).
    A panorama whose width is a multiple of PYRAMID_ALIGN and exactly twice its height is used as
    it is (the caller's array becomes level 0 and is filtered in place); any other is resampled
    once to the nearest such size. The plain Gaussian levels are built up front, the latitude
    compensation lazily in blocks of rows, only where views look.
    """

    def __init__(self, image: np.ndarray, levels: int):
        if image.ndim != 3 or image.shape[2] > 4:
            raise ValueError(f"expected an (H, W, C<=4) image, got shape {image.shape}")
        width, height = _aligned_size(image.shape[1])
        if (width, height) != image.shape[1::-1]:
            shrink = width < image.shape[1]
            image = cv2.resize(
                image, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            )
        self.width, self.height = width, height
        self.levels = [np.ascontiguousarray(image).reshape(height, width, -1)]
        self.channels = self.levels[0].shape[2]
        while len(self.levels) < min(levels, _max_levels(width, height)):
            self.levels.append(_downsample(self.levels[-1]))
        # per level and block of rows: 0 raw, 1 blurred, 2 blurred and (pole blocks) recentred
        self._state = [np.zeros(-(-lv.shape[0] // _BLOCK_ROWS), np.int8) for lv in self.levels]

    def rows(self, m: int, start: int, stop: int) -> np.ndarray:
        """Level m with at least rows [start, stop) latitude-compensated."""
        image, state = self.levels[m], self._state[m]
        last = len(state) - 1
        for block in range(
            max(start, 0) // _BLOCK_ROWS, -(-min(stop, image.shape[0]) // _BLOCK_ROWS)
        ):
            if state[block] == 2:
                continue
            polar = block in (0, last)
            # a pole block is recentred from its own rows and the next block's: blur both first
            neighbours = {block, min(block + 1, last), max(block - 1, 0)} if polar else {block}
            for b in sorted(neighbours):
                if state[b] == 0:
                    _blur_rows(image, m, b * _BLOCK_ROWS, (b + 1) * _BLOCK_ROWS)
                    state[b] = 1 if b in (0, last) else 2
            if polar:
                span = np.arange(
                    block * _BLOCK_ROWS, min((block + 1) * _BLOCK_ROWS, image.shape[0])
                )
                moves = np.abs(_centroid_sources(m, image.shape[:2])[span] - span) > _MIN_SHIFT
                _recentre_rows(image, m, span[moves])
            state[block] = 2
        return image


def _max_levels(width: int, height: int) -> int:
    """Levels that halve exactly and keep at least 4 rows."""
    levels = 1
    while width % 2 == 0 and height % 2 == 0 and height >= 8:
        levels, width, height = levels + 1, width // 2, height // 2
    return levels


def footprint_level(camera: Camera, pano_height: int, v: np.ndarray) -> np.ndarray:
    """Continuous pyramid level per pixel: log2 of its angular footprint (1/(f |d_c|^1.5) for a
    pinhole, `Camera.footprint_log2` through a lens) measured in panorama pixels (pi / H radians
    each), sharpened by an offset that depends on it and on the latitude of its panorama row v.

    The offset varies slowly across a view: in views of at least 32 x _OFFSET_GRID pixels it is
    computed every _OFFSET_GRID pixels and interpolated bilinearly.
    """
    footprint = np.float32(np.log2(pano_height / (np.pi * camera.focal))) + camera.footprint_log2()
    if min(footprint.shape) < 32 * _OFFSET_GRID:
        return sharpened_level(footprint, np.cos(equirect_row_latitude(v, pano_height)))
    grid = (slice(_OFFSET_GRID // 2, None, _OFFSET_GRID),) * 2
    small = footprint[grid]
    offset = small - sharpened_level(small, np.cos(equirect_row_latitude(v[grid], pano_height)))
    up = cv2.resize(
        offset.astype(np.float32), footprint.shape[::-1], interpolation=cv2.INTER_LINEAR
    )
    return footprint - up.reshape(footprint.shape)


def sharpened_level(footprint, cos_latitude=1.0):
    """The level sampled for a footprint level: finer by an offset interpolated between
    OFFSET_KNOTS up to the first of SHARP_LATITUDES, by POLE_OFFSET from the second on, linear in
    cos(latitude) between them (monotonic in the footprint: every slope of the offset is below
    1)."""
    footprint = np.asarray(footprint, np.float32)
    offset = np.interp(footprint, *OFFSET_KNOTS).astype(np.float32) - np.float32(POLE_OFFSET)
    full, none = np.cos(np.radians(SHARP_LATITUDES))
    weight = np.clip((np.asarray(cos_latitude, np.float32) - none) / (full - none), 0.0, 1.0)
    return footprint - np.float32(POLE_OFFSET) - offset * weight.astype(np.float32)


def bilinear_equirect(
    image: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    y_range: tuple[float, float] | None = None,
) -> np.ndarray:
    """Bilinear lookup (h, w, C) in an equirectangular image that wraps at the seam and
    interpolates across the poles (map_y in [-0.5, H - 0.5]; y_range: its min and max, when
    the caller knows them)."""
    height = image.shape[0]
    sample = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    sample = sample.reshape(map_x.shape + (-1,))
    y_low, y_high = y_range or (map_y.min(), map_y.max())
    if y_low < 0.0 or y_high > height - 1.0:
        # Past the first or last row: interpolate between the row and the one across the pole,
        # looked up in the rows (-1, 0, H-1, H).
        polar = (map_y < 0.0) | (map_y > height - 1.0)
        caps = across_pole_rows(image, np.array([-1, 0, height - 1, height]))
        polar_y = map_y[polar]
        cap_y = np.where(polar_y < 0.0, polar_y + 1.0, polar_y - height + 3.0)
        sample[polar] = cv2.remap(
            caps,
            map_x[polar][:, None],
            cap_y[:, None].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_WRAP,
        ).reshape(-1, sample.shape[-1])
    return sample


def levels_needed(cameras, pano_height: int) -> int:
    """Pyramid levels the views need, for the largest footprint of any of them (a pinhole
    view's is at its centre) with the smallest offset (POLE_OFFSET)."""
    peak = max(np.log2(pano_height / (np.pi * c.focal)) + c.footprint_peak_log2() for c in cameras)
    return max(int(np.floor(sharpened_level(peak, 0.0))) + 2, 2)


def render_view(pyramid: Pyramid, camera: Camera, align: np.ndarray | None = None) -> np.ndarray:
    """One anti-aliased view (h, w, C) of the panorama, same dtype as the pyramid.

    Every pixel blends the two pyramid levels around its footprint level. Footprints change
    smoothly across a view (a pinhole's shrink away from its centre), so a view spans two or
    three levels; each level is sampled only over boxes covering the pixels that use it (often
    the view's corners or its centre), and compensated only over the rows they read.
    """
    u, v = camera.equirect_coordinates(pyramid.width, pyramid.height, align)
    top = len(pyramid.levels) - 1
    level = np.clip(footprint_level(camera, pyramid.height, v), 0.0, top - 1e-3)
    first, last = int(np.floor(level.min())), int(np.floor(level.max()))
    v_range = float(v.min()), float(v.max())
    if first == last:  # every pixel between the same two levels (most views)
        below = _sample_level(pyramid, first, u, v, v_range)
        level -= np.float32(first)
        if not level.any():  # every pixel on the level itself (magnified views, at level 0)
            return below
        return _blend(below, _sample_level(pyramid, first + 1, u, v, v_range), level)
    lowest = np.floor(level)
    shape = (camera.height, camera.width, pyramid.channels)
    below, above = (
        np.empty(shape, pyramid.levels[0].dtype),
        np.empty(shape, pyramid.levels[0].dtype),
    )
    for m in range(first, last + 2):
        as_below, as_above = lowest == m, lowest == m - 1  # pixels using level m as either
        users = (as_below | as_above).astype(np.uint8)
        for box in _covering_boxes(users):
            # only the rows those pixels read are latitude-compensated (the box's others unused)
            low, high = cv2.minMaxLoc(v[box], users[box])[:2]
            sample = _sample_level(pyramid, m, u[box], v[box], (low, high))
            for target, used in ((below, as_below), (above, as_above)):
                cv2.copyTo(sample, used[box].astype(np.uint8), target[box])
    return _blend(below, above, (level - lowest).astype(np.float32))


def _sample_level(
    pyramid: Pyramid,
    m: int,
    u: np.ndarray,
    v: np.ndarray,
    v_range: tuple[float, float] | None = None,
) -> np.ndarray:
    """Bilinear samples of level m at level-0 coordinates (u, v): level m's pixel-centre
    coordinates are (u + 0.5) 2^-m - 0.5 (v_range: v's min and max, when known)."""
    scale, shift = np.float32(2.0**-m), np.float32(0.5 * 2.0**-m - 0.5)
    map_x, map_y = (u, v) if m == 0 else (u * scale + shift, v * scale + shift)
    low, high = v_range or (float(v.min()), float(v.max()))
    y_range = low * float(scale) + float(shift), high * float(scale) + float(shift)
    image = pyramid.rows(m, int(np.floor(y_range[0])) - 1, int(np.ceil(y_range[1])) + 2)
    return bilinear_equirect(image, map_x, map_y, y_range)


def _covering_boxes(mask: np.ndarray) -> list[tuple[slice, slice]]:
    """Boxes that together cover the set pixels of mask: per band of _BOX_ROWS rows, the bounding
    box of each run of columns with set pixels (runs less than _BOX_ROWS apart are merged).

    A level whose pixels form the corners of a view is sampled over those corners only, not over
    the whole view that their bounding box would be.
    """
    boxes = []
    for start in range(0, mask.shape[0], _BOX_ROWS):
        band = mask[start : start + _BOX_ROWS]
        columns = np.flatnonzero(band.any(axis=0))
        if not len(columns):
            continue
        breaks = np.flatnonzero(np.diff(columns) > _BOX_ROWS)
        for first, last in zip(columns[np.r_[0, breaks + 1]], columns[np.r_[breaks, -1]]):
            rows = np.flatnonzero(band[:, first : last + 1].any(axis=1))
            boxes.append((slice(start + rows[0], start + rows[-1] + 1), slice(first, last + 1)))
    return boxes


def render_views(image: np.ndarray, cameras, align: np.ndarray | None = None):
    """Render many views of one decoded panorama from one pyramid; yields (h, w, C) arrays.

    `image` is filtered in place (pass a copy to keep it).
    """
    pyramid = Pyramid(image, levels_needed(cameras, image.shape[0]))
    for camera in cameras:
        yield render_view(pyramid, camera, align)


def supersampled_view(
    image: np.ndarray,
    camera: Camera,
    align: np.ndarray | None = None,
    offset: tuple[float, float] = (0.0, 0.0),
    samples: int = REFERENCE_SAMPLES,
) -> np.ndarray:
    """What a sensor pixel integrates: each pixel the mean of samples x samples bilinear lookups
    at full resolution spread evenly over its area, (h, w, C) float32. Slow (samples^2 lookups per
    pixel): the reference the renderer is measured against. `offset` moves the pixel grid."""
    height, width = image.shape[:2]
    image = image.astype(np.float32, copy=False)  # exact lookups (OpenCV rounds 8-bit ones)
    total = np.zeros((camera.height, camera.width, image.shape[2]), np.float32)
    steps = (np.arange(samples) + 0.5) / samples - 0.5
    for dy in steps:
        for dx in steps:
            u, v = camera.equirect_coordinates(
                width, height, align, (offset[0] + dx, offset[1] + dy)
            )
            total += bilinear_equirect(image, u, v).astype(np.float32)
    return total / np.float32(samples * samples)


def _blend(below: np.ndarray, above: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """(1 - frac) * below + frac * above, per pixel, in the images' dtype."""
    if below.dtype == np.uint8 and below.shape[-1] in (1, 3, 4):
        out = cv2.blendLinear(below, above, np.float32(1.0) - frac, frac)
        return out.reshape(below.shape)
    mixed = below.astype(np.float32) + frac[..., None] * (above.astype(np.float32) - below)
    return _cast(mixed, below.dtype)
