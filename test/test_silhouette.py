"""Silhouette sources against known masks: given masks, background subtraction, dark threshold."""
import cv2
import numpy as np

from voxel_carving_ros import silhouette
from voxel_carving_ros.params import CarverParams


def _scene(rng):
    bg = rng.integers(40, 220, (120, 160, 3)).astype(np.uint8)
    bg = cv2.GaussianBlur(bg, (9, 9), 3)  # textured background
    truth = np.zeros((120, 160), np.uint8)
    cv2.circle(truth, (80, 60), 30, 1, -1)
    img = bg.copy()
    img[truth > 0] = (200, 40, 40)
    return bg, img, truth


def _iou(a, b):
    a, b = a.astype(bool), b.astype(bool)
    return (a & b).sum() / (a | b).sum()


def test_from_mask_threshold():
    m = np.array([[0, 127, 128, 255]], np.uint8)
    assert silhouette.from_mask(m).tolist() == [[0, 0, 1, 1]]
    assert silhouette.from_mask(m, threshold=200).tolist() == [[0, 0, 0, 1]]


def test_background_subtraction_noise_and_shadow():
    rng = np.random.default_rng(1)
    bg, img, truth = _scene(rng)
    noisy = np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    # a cast shadow beside the object: the background darkened to 60 %, same chromaticity
    shadow = np.zeros_like(truth)
    cv2.ellipse(shadow, (125, 90), (25, 12), 0, 0, 360, 1, -1)
    shadow &= 1 - truth
    noisy[shadow > 0] = (noisy[shadow > 0] * 0.6).astype(np.uint8)
    p = CarverParams()
    fg = silhouette.from_background(noisy, bg, p)
    assert _iou(fg, truth) > 0.97
    assert fg[shadow > 0].mean() < 0.05  # the shadow is background
    no_shadow_test = silhouette.from_background(noisy, bg, p.replace(bg_shadow_min=1.0))
    assert no_shadow_test[shadow > 0].mean() > 0.5  # without the test it would have been foreground


def test_grey_cameras_skip_the_shadow_test():
    """A mono camera (R = G = B) carries no chromaticity: a darker object there is foreground, not a
    cast shadow; the same darkening in a colour image keeps the background's chromaticity: a shadow.
    One coloured pixel anywhere (here between the grey check's samples) makes an image colour."""
    rng = np.random.default_rng(3)
    bg_grey = np.repeat(rng.integers(120, 200, (120, 160, 1)).astype(np.uint8), 3, axis=2)
    truth = np.zeros((120, 160), np.uint8)
    cv2.circle(truth, (80, 60), 25, 1, -1)
    img = bg_grey.copy()
    img[truth > 0] = (img[truth > 0] * 0.6).astype(np.uint8)  # darker by a shadow's ratio, grey
    p = CarverParams(morph_open=0, morph_close=0)
    assert _iou(silhouette.from_background(img, bg_grey, p), truth) > 0.99
    bg_colour, img_colour = bg_grey.copy(), img.copy()
    for im in (bg_colour, img_colour):
        im[77, 101] = (10, 200, 30)
    assert not silhouette._is_grey(bg_colour) and silhouette._is_grey(bg_grey)
    fg = silhouette.from_background(img_colour, bg_colour, p)
    assert fg[truth > 0].mean() < 0.01  # the shadow test ran: the darkening is a shadow there


def test_dark_threshold_with_morphology():
    img = np.zeros((100, 100, 3), np.uint8)
    cv2.rectangle(img, (30, 30), (70, 70), (90, 90, 90), -1)
    img[50, 50] = 0          # a dark pinhole inside the object
    img[5, 5] = 255          # a bright speck outside
    p = CarverParams(dark_threshold=0.19)
    raw = silhouette.from_threshold(img, p)
    assert raw[50, 50] == 0 and raw[5, 5] == 1
    closed = silhouette.from_threshold(img, p.replace(dark_dilate=2, dark_erode=2))
    assert closed[50, 50] == 1
    assert abs(int(closed.sum()) - 41 * 41) < 60
    assert silhouette.clean(raw, 1, 0)[5, 5] == 0  # opening removes the speck


def test_chroma_key_green_screen():
    img = np.zeros((80, 100, 3), np.uint8)
    img[:] = (40, 180, 50)
    img[:, :30] = (20, 90, 25)          # the same green in shadow: still backdrop
    truth = np.zeros((80, 100), np.uint8)
    cv2.circle(truth, (60, 40), 15, 1, -1)
    img[truth > 0] = (180, 120, 90)     # a skin-coloured object
    p = CarverParams(dark_threshold=0.05, chroma_key=[40, 180, 50])
    fg = silhouette.from_threshold(img, p)
    np.testing.assert_array_equal(fg, truth)
    assert silhouette.from_threshold(img, p.replace(chroma_key=[])).all()  # without the key: all bright


def test_clean_on_the_foreground_box_equals_whole_image_morphology():
    """clean() opens and closes only the padded foreground box: the result must equal OpenCV's on the
    whole image, pixel for pixel, also where the foreground touches the image border."""
    import cv2

    from voxel_carving_ros.silhouette import _disk, clean, clean_in_box

    def whole(m, o, c):
        if o > 0:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(o))
        if c > 0:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(c))
        return m

    rng = np.random.default_rng(0)
    for _ in range(300):
        h, w = (int(v) for v in rng.integers(5, 120, 2))
        m = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(0, 6))):
            cv2.circle(m, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(0, 15)), 1, -1)
        m[rng.random((h, w)) < rng.uniform(0, 0.05)] = 1
        m[rng.random((h, w)) < 0.02] = 0
        o, c = int(rng.integers(0, 4)), int(rng.integers(0, 4))
        want = whole(m.copy(), o, c)
        np.testing.assert_array_equal(clean(m.copy(), o, c), want)
        # with the mask's box given (written over in place), and the result's box
        got, box = clean_in_box(m.copy(), o, c, cv2.boundingRect(m))
        np.testing.assert_array_equal(got, want)
        assert box == (cv2.boundingRect(want) if want.any() else (0, 0, 0, 0))


def test_background_kernel_matches_a_plain_numpy_rule():
    """The integer, vectorised subtraction kernel against the rule written out in float64 numpy:
    distance above the noise-adaptive threshold, unless a shadow (darker, same chromaticity)."""
    from voxel_carving_ros.params import CarverParams
    from voxel_carving_ros.silhouette import from_background

    rng = np.random.default_rng(1)
    h, w = 97, 131
    bg = rng.integers(20, 230, (h, w, 3)).astype(np.uint8)
    img = np.clip(bg.astype(int) + rng.normal(0, 3, bg.shape), 0, 255).astype(np.uint8)
    img[10:40, 20:60] = rng.integers(0, 255, (30, 40, 3))              # an object
    img[50:80, 70:120] = (bg[50:80, 70:120] * 0.6).astype(np.uint8)   # a cast shadow
    img[60:70, 20:30] = 255 - bg[60:70, 20:30]                          # an object of inverted colour
    p = CarverParams(morph_open=0, morph_close=0)
    got = from_background(img, bg, p)
    I, B = img.astype(np.float64), bg.astype(np.float64)
    d = np.sqrt(((I - B) ** 2).sum(-1))
    sample = d.reshape(-1)[::61]
    thr = max(p.bg_threshold, p.bg_noise_k * 1.4826 * np.median(sample.astype(np.float32)))
    fg = d ** 2 > thr ** 2
    bb = (B ** 2).sum(-1)
    a = (I * B).sum(-1) / np.maximum(bb, 1e-9)
    e = ((I - a[..., None] * B) ** 2).sum(-1)
    shadow = (bb > 300) & (a >= p.bg_shadow_min) & (a < 1.0) & (e < p.bg_chroma_threshold ** 2)
    want = (fg & ~shadow).astype(np.uint8)
    assert want[10:40, 20:60].mean() > 0.8 and want[50:80, 70:120].sum() == 0  # the scene is what it says
    assert (got != want).sum() <= 2, np.argwhere(got != want)  # float32 rounding at the threshold only
    import cv2

    from voxel_carving_ros.silhouette import foreground

    for width in (131, 128):  # the kernel's own bounding box, rows of whole 8-byte words or not
        mask, box = foreground(img[:, :width].copy(), bg[:, :width].copy(), p)
        assert box == cv2.boundingRect(mask) and box[2] > 30
        mask, box = foreground(bg[:, :width].copy(), bg[:, :width].copy(), p)  # nothing in front
        assert box == (0, 0, 0, 0) and not mask.any()


def test_all_cameras_at_once_equals_one_by_one():
    """foreground_many (one parallel region for every camera) gives each camera exactly foreground()'s
    mask and box: images of different sizes, a grey camera (no shadow test), one with nothing in front,
    morphology on, more cameras than one tuple step, and the given buffers written in."""
    rng = np.random.default_rng(7)
    p = CarverParams()
    images, backgrounds = [], []
    for c in range(11):
        h, w = int(rng.integers(40, 90)), int(rng.integers(50, 120))
        bg = rng.integers(20, 230, (h, w, 3)).astype(np.uint8)
        if c == 3:  # a mono camera stored as RGB
            bg[:] = bg[..., :1]
        img = np.clip(bg.astype(int) + rng.normal(0, 3, bg.shape), 0, 255).astype(np.uint8)
        if c != 5:  # camera 5 sees the empty scene
            y, x = int(rng.integers(0, h // 2)), int(rng.integers(0, w // 2))
            img[y:y + h // 3, x:x + w // 3] = rng.integers(0, 255, 3)
            shade = np.s_[h // 2:h // 2 + 8, w // 2:w // 2 + 12]  # a cast shadow
            img[shade] = (bg[shade] * 0.6).astype(np.uint8)
        if c == 3:
            img[:] = img[..., :1]
        images.append(img)
        backgrounds.append(bg)
    one = [silhouette.foreground(i, b, p) for i, b in zip(images, backgrounds)]
    bufs = [np.full(i.shape[:2], 7, np.uint8) if c % 2 else None for c, i in enumerate(images)]
    many = silhouette.foreground_many(images, backgrounds, p, [None] * len(images), bufs)
    assert [box for _, box in many] == [box for _, box in one]
    for c, ((m, _), (want, _)) in enumerate(zip(many, one)):
        assert np.array_equal(m, want), c
        assert bufs[c] is None or np.shares_memory(m, bufs[c])
    assert one[5][1] == (0, 0, 0, 0) and sum(bool(b[2]) for _, b in one) == 10


def test_pipeline_subtracts_into_the_mask_stack(synth_capture):
    """Background silhouettes are written straight into the mask stack the next build reuses (no copy
    into it): frame after frame the stack holds exactly what from_background gives each image, its
    summed-area tables count them, and the hull is the reference's on those masks. (The subtraction
    itself is tested against plain numpy above; this is about the buffers.)"""
    from voxel_carving_ros.capture import Capture
    from voxel_carving_ros.carving.visual_hull import visual_hull_reference
    from voxel_carving_ros.pipeline import Reconstructor

    cap = Capture(synth_capture("moving", n_cameras=4, frames=3))
    p = CarverParams(silhouettes="background", resolution=24)
    backgrounds = {c: cap.background(c) for c in cap.rig.names}
    rec = Reconstructor(cap.rig, p, backgrounds)
    for n, frame in enumerate(cap.frames):
        images = {c: cap.image(c, frame) for c in cap.rig.names}
        r = rec.reconstruct(images)
        stack = rec._stack
        # plain subtraction, a fresh threshold per camera (the scenes' noise is below bg_threshold)
        truth = [silhouette.from_background(images[c], backgrounds[c], p) for c in cap.rig.names]
        assert truth[0].any() and all(np.array_equal(t, s) for t, s in zip(truth, stack.masks))
        sat_total = [int(stack.sat[c, stack.box[c, 3], stack.box[c, 2]]) for c in range(len(truth))]
        assert sat_total == [int(t.sum()) for t in truth] == list(stack.count)
        np.testing.assert_array_equal(r.occupancy, visual_hull_reference(stack.P, truth, r.grid))
        if n:  # from the second frame set on, the masks were made in the stack itself
            sils = rec.silhouettes(images)
            assert all(np.shares_memory(s, stack.masks[c]) for c, s in enumerate(sils))
