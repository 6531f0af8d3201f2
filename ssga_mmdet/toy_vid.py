"""ToyVID: small synthetic videos that behave like ImageNet VID where temporal aggregation
matters.

Four classes share two silhouettes and differ only in a fine texture (period 3.5-6.5 px at
128 px): disc_stripes / disc_dots and square_stripes / square_checks. A blurred, defocused
or noisy frame turns a pair into the same blob, while a sharp frame a few steps back tells
them apart. Objects (1-4 a video, small to large) move smoothly at slow / medium / fast
speeds, change scale, rotate a little, enter and leave the view and occlude each other, over
a textured, cluttered background (flat look-alikes of the shapes, striped and grid patches)
that the camera may pan across. Degradations come in bursts of 1-3 frames, one starting with
probability ``BURST_START_PROB`` on each non-degraded frame: camera-shake motion blur,
defocus, low-light noise, a near-camera occluder passing through. Nothing in a frame marks
what kind of frame it is; the flags live only in the json.

Layout under ``out_dir`` (ImageNet VID's folders, mmtracking's COCO-VID json)::

    Data/VID/{train,val}/<video>/<frame:06d>.JPEG         JPEG quality 95
    Annotations/VID/{train,val}/<video>/<frame:06d>.xml   ILSVRC VID schema, <name> = class
    ImageSets/VID_train_15frames.txt, VID_val_videos.txt  the FGFA lists: ``video 1 frame N``
    annotations/toy_vid_{train,val}.json                  COCO-VID

Json fields: ``categories`` [{id (1-based), name}]; ``videos`` [{id, name}], name = the
video folder relative to Data/VID (``train/toyvid_train_0003``, as mmtracking's ImageNet VID
json); ``images`` [{id, video_id, frame_id (0-based), file_name (relative to Data/VID),
height, width, is_vid_train_frame, degraded, degradation ('none' or one of
``DEGRADATIONS``)}]; ``annotations`` [{id, video_id, image_id, category_id, instance_id
(unique in the split), bbox [x, y, w, h], area (= w * h), iscrowd 0, occluded 0/1,
generated 0}]. Ids are 1-based and dense, in video then frame order.

Boxes: an object pixel is visible when at least half of its colour comes from the object
(its coverage times the transparency of everything in front, the occluder's smear included).
The box is the pixel extent of the visible pixels: ``xmin`` = first visible column,
``xmax`` = last visible column + 1 (rows alike). The XML holds these ints and the json the
same numbers as floats (``w = xmax - xmin``), so converting the folder gives the json's
boxes back. An object gets no box when less than ``MIN_VISIBLE_FRACTION`` of its area is
visible (out of view or hidden); ``occluded`` = 1 when something in front hides more than
10% of its in-view part.

Every train frame is a training key frame (``is_vid_train_frame``, also listed in
ImageSets): the videos are short and each frame differs in its degradation, so FGFA's
15-frame subsampling would only throw data away, and training length is set in iterations
anyway. Val frames carry False, as in mmtracking's ImageNet VID json.

Determinism: each video draws from its own ``SeedSequence(seed, spawn_key=(split, video))``
(train and val have different split keys), so a seed gives byte-identical json, XML and
pixels, and a video stays the same when the number of videos changes.
"""
import json
import math
import os
import os.path as osp
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import cv2
import numpy as np

TOY_VID_CLASSES = ('disc_stripes', 'disc_dots', 'square_stripes', 'square_checks')
TOY_VID_CATEGORIES = [dict(id=i + 1, name=name) for i, name in enumerate(TOY_VID_CLASSES)]
DEGRADATIONS = ('motion_blur', 'defocus', 'noise', 'occluder')
DEGRADATION_PROBS = (0.35, 0.25, 0.2, 0.2)
BURST_START_PROB = 0.2
MAX_BURST_LEN = 3
MIN_VISIBLE_FRACTION = 0.15
SPLITS = ('train', 'val')
# Share of the frame interval the shutter is open: how far a moving thing smears.
EXPOSURE = 0.5
# Pixel-scale parameters below are for 128 px frames and scale with the frame size.
REFERENCE_SIZE = 128
# Box-side ranges (px at 128) per COCO area bucket: small < 32^2, medium, large > 96^2.
SIZE_BUCKETS = {'small': (10, 30), 'medium': (34, 80), 'large': (100, 120)}
SIZE_BUCKET_PROBS = (0.45, 0.4, 0.15)
# Speed as a share of the object's size per frame, and the largest |log-scale change| per
# frame, drawn uniformly per object. Motion IoU at +-10 frames of a 1-D shift is
# (1 - 10 v) / (1 + 10 v): slow > 0.9, medium 0.7-0.9, fast < 0.7 before camera motion.
SPEED_BUCKETS = {'slow': (0.0, 0.003, 0.002), 'medium': (0.008, 0.014, 0.005),
                 'fast': (0.025, 0.06, 0.01)}


@dataclass
class _Instance:
    """One object track; per-frame arrays have shape (T,), positions in image pixels."""
    label: int
    track_id: int
    cx: np.ndarray
    cy: np.ndarray
    half: np.ndarray  # half the side of the unrotated shape (the disc's radius)
    angle: np.ndarray  # in-plane rotation, radians
    period: np.ndarray  # texture period in px; the texture is painted on, so it scales
    texture_angle: float
    paper: np.ndarray  # (3,) RGB in [0, 255]
    ink: np.ndarray  # (3,) RGB in [0, 255]


def make_toy_vid(out_dir, seed=0, num_videos=(96, 24), num_frames=20, size=128,
                 on_video=None):
    """Write a ToyVID dataset under ``out_dir`` (layout and fields: module docstring).

    The default split (96 x 20 train frames, 24 x 20 val frames, 128 px) takes seconds. Many
    short videos rather than few long ones: a detector learns the textures from the variety
    of objects (each with its own colours, period and orientation), not from more frames of
    the same ones.

    Args:
        out_dir (str): dataset root; must not hold a ToyVID dataset already.
        seed (int): root of every random stream.
        num_videos (tuple[int, int]): number of (train, val) videos.
        num_frames (int): frames per video (20-60 intended).
        size (int): frame width = height in px (128-256 intended).
        on_video (callable, optional): called with no argument after each written video.

    Returns:
        dict: ``train`` / ``val`` json paths, ``img_root`` (Data/VID), ``xml_root``
        (Annotations/VID).
    """
    paths = dict(img_root=osp.join(out_dir, 'Data', 'VID'),
                 xml_root=osp.join(out_dir, 'Annotations', 'VID'))
    if osp.exists(paths['img_root']) or osp.exists(paths['xml_root']):
        # Videos left from a larger earlier run would be picked up by folder readers.
        raise FileExistsError(f'{out_dir} already holds VID data; use an empty folder')
    for folder in ('annotations', 'ImageSets'):
        os.makedirs(osp.join(out_dir, folder), exist_ok=True)
    for split_index, (split, count) in enumerate(zip(SPLITS, num_videos)):
        # COCO's own info field: what made the split, so that a reader can check which
        # dataset a folder holds (the study refuses a folder of another seed)
        coco = dict(info=dict(description='ToyVID', seed=seed, num_frames=num_frames,
                              size=size),
                    categories=TOY_VID_CATEGORIES, videos=[], images=[], annotations=[])
        for video_index in range(count):
            rng_seq = np.random.SeedSequence(seed, spawn_key=(split_index, video_index))
            _add_video(coco, paths, f'{split}/toyvid_{split}_{video_index:04d}',
                       render_video(rng_seq, num_frames, size), split == 'train')
            if on_video is not None:
                on_video()
        paths[split] = osp.join(out_dir, 'annotations', f'toy_vid_{split}.json')
        with open(paths[split], 'w') as f:
            json.dump(coco, f)
        _write_frame_list(out_dir, split, coco['videos'], num_frames)
    return paths


def _add_video(coco, paths, video_name, frames, is_train):
    """Write one video's JPEGs and XMLs and append its entries to the ``coco`` dict."""
    video_id = len(coco['videos']) + 1
    coco['videos'].append(dict(id=video_id, name=video_name))
    first_instance_id = 1 + max((a['instance_id'] for a in coco['annotations']), default=0)
    instance_ids = {}  # track id -> instance id, in order of first appearance
    for frame_id, (image, objects, degradation) in enumerate(frames):
        stem = f'{video_name}/{frame_id:06d}'
        _write_jpeg(osp.join(paths['img_root'], stem + '.JPEG'), image)
        _write_xml(osp.join(paths['xml_root'], stem + '.xml'), video_name, frame_id,
                   image.shape[:2], objects)
        image_id = len(coco['images']) + 1
        coco['images'].append(dict(
            id=image_id, video_id=video_id, frame_id=frame_id, file_name=stem + '.JPEG',
            height=image.shape[0], width=image.shape[1], is_vid_train_frame=is_train,
            degraded=degradation != 'none', degradation=degradation))
        for obj in objects:
            instance_id = instance_ids.setdefault(
                obj['track_id'], first_instance_id + len(instance_ids))
            x1, y1, x2, y2 = obj['box']
            coco['annotations'].append(dict(
                id=len(coco['annotations']) + 1, video_id=video_id, image_id=image_id,
                category_id=obj['label'] + 1, instance_id=instance_id,
                bbox=[float(x1), float(y1), float(x2 - x1), float(y2 - y1)],
                area=float((x2 - x1) * (y2 - y1)), iscrowd=0, occluded=obj['occluded'],
                generated=0))


def render_video(rng_seq, num_frames, size):
    """Render one video.

    Args:
        rng_seq (np.random.SeedSequence): the video's random stream.

    Returns:
        list of (image, objects, degradation), one per frame: image (size, size, 3) uint8
        RGB; objects [{track_id, label (0-based), box (x1, y1, x2, y2) ints (x2, y2
        exclusive), occluded 0/1}], nearest last; degradation 'none' or one of
        ``DEGRADATIONS``.
    """
    scene_rng, degrade_rng, noise_rng = (np.random.default_rng(s) for s in rng_seq.spawn(3))
    px = size / REFERENCE_SIZE
    cam_velocity = _camera_velocity(scene_rng, px)
    background = _Background(scene_rng, size, num_frames, cam_velocity)
    num_objects = scene_rng.choice([1, 2, 3, 4], p=[0.25, 0.35, 0.25, 0.15])
    instances = [_sample_instance(scene_rng, k, num_frames, size, cam_velocity)
                 for k in range(num_objects)]  # far to near
    schedule = _degradation_schedule(degrade_rng, num_frames)
    occluders = _occluder_states(degrade_rng, schedule, instances, size)
    frames = []
    for t, (kind, burst) in enumerate(schedule):
        shake = np.zeros(2)
        if kind == 'motion_blur':  # the shake wobbles a little from frame to frame
            shake = burst['shake'] * px * degrade_rng.uniform(0.8, 1.2)
        canvas = background.view(t, shake)
        for inst in instances:
            smear = EXPOSURE * np.array([_rate(inst.cx, t), _rate(inst.cy, t)]) + shake
            layer = _render_instance(inst, t, size, margin=np.hypot(*smear) / 2 + 2)
            canvas = _composite(canvas, layer, smear)
        occluder_alpha = np.zeros((size, size), np.float32)
        if kind == 'occluder':
            occluder_rgb, occluder_alpha = _render_occluder(occluders[t], size, px)
            canvas = canvas * (1.0 - occluder_alpha[..., None]) + occluder_rgb
        elif kind == 'defocus':
            kernel = _disk_kernel(degrade_rng.uniform(3.5, 5.5) * px)
            canvas = cv2.filter2D(canvas, -1, kernel, borderType=cv2.BORDER_REFLECT)
        elif kind == 'noise':
            canvas = _low_light(canvas, degrade_rng, noise_rng, px)
        canvas = canvas + noise_rng.normal(0.0, 2.0, canvas.shape)  # there is always some
        image = np.clip(np.rint(canvas), 0, 255).astype(np.uint8)
        frames.append((image, _visible_boxes(instances, t, size, occluder_alpha), kind))
    return frames


def _visible_boxes(instances, t, size, occluder_alpha):
    """Annotations of frame t (rules in the module docstring), far to near."""
    objects = []
    transparency_in_front = 1.0 - occluder_alpha  # (size, size)
    for inst in reversed(instances):  # near to far
        alpha = _shape_alpha(inst, t, size)
        visible = alpha * transparency_in_front >= 0.5
        transparency_in_front = transparency_in_front * (1.0 - alpha)
        num_visible = int(visible.sum())
        full_area = (math.pi if _shape(inst) == 'disc' else 4.0) * inst.half[t] ** 2
        if num_visible < max(MIN_VISIBLE_FRACTION * full_area, 4):
            continue
        ys, xs = np.nonzero(visible)
        in_view = int((alpha >= 0.5).sum())
        objects.insert(0, dict(
            track_id=inst.track_id, label=inst.label,
            box=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1),
            occluded=int(in_view - num_visible > 0.1 * in_view)))
    return objects


# --- scene --------------------------------------------------------------------------

def _camera_velocity(rng, px):
    """(2,) px/frame: half the videos are shot from a tripod, the rest pan slowly."""
    if rng.random() < 0.5:
        return np.zeros(2)
    direction = rng.uniform(0, 2 * math.pi)
    return rng.uniform(0.05, 0.25) * px * np.array([math.cos(direction), math.sin(direction)])


def _sample_instance(rng, track_id, num_frames, size, cam_velocity):
    """An object track in image coordinates (its own motion minus the camera's). Class,
    size, speed, colours and texture are drawn independently, so only the texture tells
    the class of a disc or a square."""
    px = size / REFERENCE_SIZE
    lo, hi = list(SIZE_BUCKETS.values())[rng.choice(len(SIZE_BUCKETS), p=SIZE_BUCKET_PROBS)]
    side = math.exp(rng.uniform(math.log(lo), math.log(hi))) * px
    v_lo, v_hi, max_growth = list(SPEED_BUCKETS.values())[rng.integers(len(SPEED_BUCKETS))]
    speed = rng.uniform(v_lo, v_hi) * side
    growth = rng.uniform(-max_growth, max_growth)
    heading = rng.uniform(0, 2 * math.pi) + rng.uniform(-0.03, 0.03) * np.arange(num_frames)
    # Anchored at a random frame where the object is inside the view, so fast objects
    # enter or leave at random times while slow ones stay.
    anchor = rng.integers(num_frames)
    rel_t = np.arange(num_frames) - anchor
    step = np.stack([np.cos(heading), np.sin(heading)], 1) * speed - cam_velocity
    offset = np.cumsum(step, 0) - np.cumsum(step, 0)[anchor]
    start = rng.uniform(0.15, 0.85, 2) * size
    half = np.clip(side / 2 * np.exp(growth * rel_t), 4 * px, 0.55 * size)
    period = np.clip(side * rng.uniform(0.09, 0.14), 3.5 * px, 6.5 * px) * half / half[anchor]
    paper, ink = _texture_colours(rng)
    return _Instance(
        label=int(rng.integers(len(TOY_VID_CLASSES))), track_id=track_id,
        cx=start[0] + offset[:, 0], cy=start[1] + offset[:, 1], half=half,
        angle=rng.uniform(-0.35, 0.35) + rng.uniform(-0.005, 0.005) * rel_t,
        period=period, texture_angle=rng.uniform(0, math.pi), paper=paper, ink=ink)


def _texture_colours(rng):
    """Two RGB colours with clearly different luminance; their distribution is the same
    for every class, so colour tells nothing about the class."""
    luma = np.array([0.299, 0.587, 0.114])
    while True:
        paper, ink = rng.uniform(15, 240, (2, 3))
        if abs(luma @ (paper - ink)) > 60:
            return paper, ink


def _rate(track, t):
    """Per-frame rate of change of a (T,) track at frame t (central difference)."""
    lo, hi = max(t - 1, 0), min(t + 1, len(track) - 1)
    return (track[hi] - track[lo]) / max(hi - lo, 1)


class _Background:
    """A textured, cluttered canvas larger than the frame that the camera pans over."""

    def __init__(self, rng, size, num_frames, cam_velocity):
        self.size = size
        travel = np.abs(cam_velocity) * num_frames
        margin = int(math.ceil(travel.max())) + 8
        side = size + 2 * margin
        # The camera starts on the side it moves away from.
        self.origin = margin - np.sign(cam_velocity) * travel / 2
        self.cam_velocity = cam_velocity
        self.canvas = _clutter(rng, side, size / REFERENCE_SIZE)

    def view(self, t, shake):
        """(size, size, 3) float32 crop at frame t, smeared along the shake vector."""
        x0, y0 = self.origin + self.cam_velocity * t
        crop = cv2.warpAffine(self.canvas, np.float32([[1, 0, -x0], [0, 1, -y0]]),
                              (self.size, self.size), flags=cv2.INTER_CUBIC,
                              borderMode=cv2.BORDER_REFLECT)
        if np.hypot(*shake) >= 1.0:
            crop = cv2.filter2D(crop, -1, _line_kernel(shake), borderType=cv2.BORDER_REFLECT)
        return crop


def _clutter(rng, side, px):
    """(side, side, 3) float32: smooth colour field, fine grain, flat shapes (some disc- and
    square-like, i.e. untextured look-alikes of the objects) and striped / grid patches."""
    canvas = np.full((side, side, 3), rng.uniform(70, 180, 3), np.float32)
    for cells, amplitude in ((3, 30), (7, 18), (16, 10)):
        field = rng.normal(0, 1, (cells, cells, 3)).astype(np.float32)
        canvas += amplitude * cv2.resize(field, (side, side), interpolation=cv2.INTER_CUBIC)
    grain = cv2.GaussianBlur(rng.normal(0, 1, (side, side)).astype(np.float32), (0, 0), 0.8)
    canvas += 12 * grain[..., None] * (rng.random() < 0.7)
    image = np.clip(canvas, 0, 255).astype(np.uint8)
    for _ in range(int(rng.integers(12, 30))):
        layer = image.copy()
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        centre = tuple(int(c) for c in rng.integers(0, side, 2))
        r = int(rng.uniform(4, 40) * px)
        kind = rng.integers(4)
        if kind == 0:
            cv2.ellipse(layer, centre, (r, int(r * rng.uniform(0.3, 1.0))),
                        rng.uniform(0, 180), 0, 360, colour, -1, cv2.LINE_AA)
        elif kind == 1:
            box = cv2.boxPoints((centre, (2 * r, 2 * r * rng.uniform(0.2, 1.0)),
                                 rng.uniform(0, 180)))
            cv2.fillPoly(layer, [np.int32(box)], colour, cv2.LINE_AA)
        elif kind == 2:
            end = tuple(int(c) for c in rng.integers(0, side, 2))
            cv2.line(layer, centre, end, colour, int(rng.integers(1, 5)), cv2.LINE_AA)
        else:
            points = np.int32(np.array(centre) + rng.normal(0, r, (int(rng.integers(3, 7)), 2)))
            cv2.fillPoly(layer, [points], colour, cv2.LINE_AA)
        opacity = rng.uniform(0.4, 1.0)
        image = cv2.addWeighted(layer, opacity, image, 1 - opacity, 0)
    # Real scenes are far less saturated than uniform random colours.
    canvas = image.astype(np.float32)
    canvas = 0.6 * canvas + 0.4 * canvas.mean(2, keepdims=True)
    for _ in range(int(rng.integers(0, 3))):
        # Elongated striped / grid patches (fences, fabric): texture alone is no detector.
        mask = np.zeros((side, side), np.uint8)
        length = rng.uniform(40, 90) * px
        box = cv2.boxPoints((tuple(rng.uniform(0, side, 2)),
                             (length, length / rng.uniform(3, 6)), rng.uniform(0, 180)))
        cv2.fillPoly(mask, [np.int32(box)], 1, cv2.LINE_AA)
        ys, xs = np.mgrid[:side, :side].astype(np.float32)
        theta, period = rng.uniform(0, math.pi), rng.uniform(3.5, 6.5) * px
        c, s = math.cos(theta), math.sin(theta)
        wave = np.sin(2 * math.pi * (c * xs + s * ys) / period)
        if rng.random() < 0.5:  # a grid
            wave = wave * np.sin(2 * math.pi * (c * ys - s * xs) / period)
        ink = np.clip(0.5 + wave * period / (2 * math.pi), 0, 1)[..., None]
        patch = rng.uniform(20, 235, 3) * (1 - ink) + rng.uniform(20, 235, 3) * ink
        canvas = np.where(mask[..., None] > 0, patch, canvas).astype(np.float32)
    return canvas


# --- objects ------------------------------------------------------------------------

def _window(inst, t, size, margin=0.0):
    """Integer (x0, y0, x1, y1) pixel window holding the object at frame t, clipped."""
    reach = inst.half[t] * math.sqrt(2) + 2 + margin
    x0, x1 = max(int(inst.cx[t] - reach), 0), min(int(math.ceil(inst.cx[t] + reach)), size)
    y0, y1 = max(int(inst.cy[t] - reach), 0), min(int(math.ceil(inst.cy[t] + reach)), size)
    return x0, y0, x1, y1


def _local_coords(inst, t, window):
    """Pixel-centre coordinates in the object's rotated frame, each (h, w), in px."""
    x0, y0, x1, y1 = window
    ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float32) + 0.5
    dx, dy = xs - inst.cx[t], ys - inst.cy[t]
    c, s = math.cos(inst.angle[t]), math.sin(inst.angle[t])
    return c * dx + s * dy, -s * dx + c * dy


def _shape(inst):
    return TOY_VID_CLASSES[inst.label].split('_')[0]


def _silhouette(inst, u, v, half):
    """Antialiased coverage (1 px ramp) of the disc or square."""
    if _shape(inst) == 'disc':
        signed_distance = np.sqrt(u * u + v * v) - half
    else:
        signed_distance = np.maximum(np.abs(u), np.abs(v)) - half
    return np.clip(0.5 - signed_distance, 0, 1)


def _shape_alpha(inst, t, size):
    """(size, size) float32 geometric coverage of the object at frame t."""
    alpha = np.zeros((size, size), np.float32)
    x0, y0, x1, y1 = window = _window(inst, t, size)
    if x1 > x0 and y1 > y0:
        alpha[y0:y1, x0:x1] = _silhouette(inst, *_local_coords(inst, t, window), inst.half[t])
    return alpha


def _texture_ink(inst, u, v, period):
    """Ink share in [0, 1] with mean 0.5 for every texture, so that a blur leaves the same
    average colour whatever the class; edges are antialiased over about 1 px."""
    c, s = math.cos(inst.texture_angle), math.sin(inst.texture_angle)
    a, b = (c * u + s * v) / period, (-s * u + c * v) / period
    texture = TOY_VID_CLASSES[inst.label].split('_')[1]
    if texture == 'dots':
        # A disc of radius r with a 1 px linear ramp inks pi (r^2 + 1/12): half a cell.
        radius = math.sqrt(period ** 2 / (2 * math.pi) - 1 / 12)
        dist = np.hypot(a - np.round(a), b - np.round(b)) * period
        return np.clip(radius - dist + 0.5, 0, 1)
    wave = np.sin(2 * math.pi * a)
    if texture == 'checks':
        wave = wave * np.sin(2 * math.pi * b)
    return np.clip(0.5 + wave * period / (2 * math.pi), 0, 1)


def _render_instance(inst, t, size, margin):
    """Object layer in a window with room for a smear: (x0, y0, rgb (h, w, 3), alpha (h, w))."""
    x0, y0, x1, y1 = window = _window(inst, t, size, margin)
    if x1 <= x0 or y1 <= y0:
        return None
    u, v = _local_coords(inst, t, window)
    ink = _texture_ink(inst, u, v, inst.period[t])[..., None]
    rgb = (inst.paper * (1 - ink) + inst.ink * ink).astype(np.float32)
    return x0, y0, rgb, _silhouette(inst, u, v, inst.half[t]).astype(np.float32)


def _composite(canvas, layer, smear):
    """Alpha-over a layer, smeared along ``smear`` (2,) px like a moving thing during the
    exposure (colour and coverage blurred together, i.e. premultiplied)."""
    if layer is None:
        return canvas
    x0, y0, rgb, alpha = layer
    premultiplied = rgb * alpha[..., None]
    if np.hypot(*smear) >= 1.0:
        kernel = _line_kernel(smear)
        premultiplied = cv2.filter2D(premultiplied, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        alpha = cv2.filter2D(alpha, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    h, w = alpha.shape
    region = canvas[y0:y0 + h, x0:x0 + w]
    canvas[y0:y0 + h, x0:x0 + w] = region * (1 - alpha[..., None]) + premultiplied
    return canvas


# --- degradations -------------------------------------------------------------------

def _degradation_schedule(rng, num_frames):
    """[(kind, burst)] per frame: kind 'none' or one of DEGRADATIONS; burst a dict shared
    by the frames of one burst: 'start', 'length' and, for motion blur, 'shake' ((2,) px
    at 128 px, the camera's smear during the exposure)."""
    schedule, t = [], 0
    while t < num_frames:
        if rng.random() >= BURST_START_PROB:
            schedule.append(('none', {}))
            t += 1
            continue
        kind = DEGRADATIONS[rng.choice(len(DEGRADATIONS), p=DEGRADATION_PROBS)]
        length = int(min(rng.integers(1, MAX_BURST_LEN + 1), num_frames - t))
        burst = dict(start=t, length=length)
        if kind == 'motion_blur':
            direction = rng.uniform(0, 2 * math.pi)
            burst['shake'] = rng.uniform(8, 14) * np.array(
                [math.cos(direction), math.sin(direction)])
        schedule += [(kind, burst)] * length
        t += length
    return schedule


def _occluder_states(rng, schedule, instances, size):
    """{frame index: occluder state} for the occluder frames. A near-camera thing (an arm, a
    passer-by) sweeps across the view during the burst, aimed at one visible object."""
    states = {}
    for t, (kind, burst) in enumerate(schedule):
        if kind != 'occluder' or t != burst['start']:
            continue
        middle = burst['start'] + (burst['length'] - 1) / 2
        inside = [inst for inst in instances
                  if 0 <= inst.cx[int(middle)] < size and 0 <= inst.cy[int(middle)] < size]
        if inside:
            target = inside[rng.integers(len(inside))]
            aim = np.array([target.cx[int(middle)], target.cy[int(middle)]])
        else:
            aim = rng.uniform(0.2, 0.8, 2) * size
        heading = rng.uniform(-0.4, 0.4) + math.pi * (rng.random() < 0.5)
        velocity = rng.uniform(0.25, 0.45) * size * np.array(
            [math.cos(heading), math.sin(heading)])
        shape = dict(half_axes=(rng.uniform(0.12, 0.25) * size, rng.uniform(0.5, 0.9) * size),
                     tilt=rng.uniform(-0.3, 0.3), colour=rng.uniform(10, 90, 3))
        for k in range(burst['length']):
            frame = burst['start'] + k
            states[frame] = dict(shape, centre=aim + velocity * (frame - middle),
                                 velocity=velocity)
    return states


def _render_occluder(state, size, px):
    """Premultiplied rgb (size, size, 3) and coverage (size, size) of the occluder: an
    ellipse smeared along its fast motion and out of focus (it is close to the lens)."""
    ys, xs = np.mgrid[:size, :size].astype(np.float32) + 0.5
    dx, dy = xs - state['centre'][0], ys - state['centre'][1]
    c, s = math.cos(state['tilt']), math.sin(state['tilt'])
    a, b = state['half_axes']
    radius = np.hypot((c * dx + s * dy) / a, (-s * dx + c * dy) / b)
    alpha = np.clip((1.0 - radius) * min(a, b), 0, 1).astype(np.float32)
    alpha = cv2.filter2D(alpha, -1, _line_kernel(EXPOSURE * state['velocity']),
                         borderType=cv2.BORDER_CONSTANT)
    alpha = cv2.GaussianBlur(alpha, (0, 0), 2.0 * px)
    shading = (0.75 + 0.25 * np.clip(1.0 - radius, 0, 1))[..., None]
    rgb = (state['colour'] * shading * alpha[..., None]).astype(np.float32)
    return rgb, alpha


def _low_light(canvas, rng, noise_rng, px):
    """Underexposure, sensor noise, the camera's denoiser smearing it into blotches about
    the size of the texture, then the gain brought back up (which amplifies the noise)."""
    gain = rng.uniform(0.15, 0.3)
    dark = canvas * gain + noise_rng.normal(0.0, rng.uniform(6, 9), canvas.shape)
    dark = cv2.GaussianBlur(dark.astype(np.float32), (0, 0), 1.2 * px)
    return dark / gain * 0.85


def _line_kernel(vector):
    """Normalised kernel of a straight smear along ``vector`` (2,) px (x, y), centred."""
    length = float(np.hypot(*vector))
    radius = int(math.ceil(np.abs(vector).max() / 2)) + 1
    kernel = np.zeros((2 * radius + 1, 2 * radius + 1), np.float32)
    steps = np.linspace(-0.5, 0.5, max(int(math.ceil(length * 4)), 2))
    xs, ys = radius + steps * vector[0], radius + steps * vector[1]
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for ox, oy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                           (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + oy, x0 + ox), weight)
    return kernel / kernel.sum()


def _disk_kernel(radius):
    """Normalised antialiased disc (defocus point spread function) of ``radius`` px."""
    r = int(math.ceil(radius)) + 1
    ys, xs = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float32)
    kernel = np.clip(radius + 0.5 - np.hypot(xs, ys), 0, 1)
    return kernel / kernel.sum()


# --- writers ------------------------------------------------------------------------

def _write_jpeg(path, image):
    os.makedirs(osp.dirname(path), exist_ok=True)
    ok, data = cv2.imencode('.jpg', cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok, path
    with open(path, 'wb') as f:
        f.write(data.tobytes())


def _write_xml(path, video_name, frame_id, shape, objects):
    """ILSVRC VID frame annotation, tags in the order of the ImageNet VID files; ``shape``
    is (height, width) and ``<folder>`` the video folder relative to the split's."""
    root = ET.Element('annotation')
    ET.SubElement(root, 'folder').text = video_name.split('/', 1)[1]
    ET.SubElement(root, 'filename').text = f'{frame_id:06d}'
    ET.SubElement(ET.SubElement(root, 'source'), 'database').text = 'ToyVID'
    size = ET.SubElement(root, 'size')
    ET.SubElement(size, 'width').text = str(shape[1])
    ET.SubElement(size, 'height').text = str(shape[0])
    for obj in objects:
        obj_el = ET.SubElement(root, 'object')
        ET.SubElement(obj_el, 'trackid').text = str(obj['track_id'])
        ET.SubElement(obj_el, 'name').text = TOY_VID_CLASSES[obj['label']]
        box_el = ET.SubElement(obj_el, 'bndbox')
        x1, y1, x2, y2 = obj['box']
        for tag, value in (('xmax', x2), ('xmin', x1), ('ymax', y2), ('ymin', y1)):
            ET.SubElement(box_el, tag).text = str(value)
        ET.SubElement(obj_el, 'occluded').text = str(obj['occluded'])
        ET.SubElement(obj_el, 'generated').text = '0'
    tree = ET.ElementTree(root)
    ET.indent(tree, '\t')
    os.makedirs(osp.dirname(path), exist_ok=True)
    tree.write(path, encoding='unicode')


def _write_frame_list(out_dir, split, videos, num_frames):
    """FGFA-style lists (``video 1 frame num_frames`` lines) that ILSVRC converters read:
    every train frame as a training frame, every val video once."""
    name = dict(train='VID_train_15frames.txt', val='VID_val_videos.txt')[split]
    frames = range(num_frames) if split == 'train' else [0]
    with open(osp.join(out_dir, 'ImageSets', name), 'w') as f:
        f.writelines(f'{v["name"]} 1 {frame} {num_frames}\n' for v in videos for frame in frames)
