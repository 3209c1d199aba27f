import numpy as np
import torch

from services.reward.preprocess import FOCUS_FILL, moving_masks, object_masks
from tools.train.goal_peak import displace, sample_moves

RED, BLUE = (0.85, 0.12, 0.1), (0.12, 0.32, 0.85)


def _scene(size=40):
    """A prepared focus frame: a red object resting on a blue target, the rest the focus fill."""
    img = np.full((size, size, 3), FOCUS_FILL, np.uint8)
    img[20:30, 10:30] = (31, 82, 217)  # target
    img[12:20, 14:24] = (160, 22, 18)  # object, shaded darker than its reference colour
    return img.transpose(2, 0, 1)[None].copy()


def test_object_mask_is_the_object_colour_only():
    f = _scene()
    m = object_masks(f, (RED, BLUE))[0]
    assert m.sum() == 8 * 10
    assert m[12:20, 14:24].all() and not m[20:30].any()


def test_moving_masks_tell_the_object_by_motion_whatever_its_colour():
    """Scene-hidden frames: a white target that stands still, an object of two colours (one gray, as
    plug_in's prongs) that moves towards it; the masks are the object's pixels, neither colour named."""
    frames = []
    for x in range(2, 22, 2):
        img = np.full((40, 40, 3), FOCUS_FILL, np.uint8)
        img[28:36, 10:30] = (235, 235, 228)  # white target
        img[6:12, x:x + 6] = (240, 180, 20)  # yellow body
        img[12:14, x + 1:x + 5] = (195, 190, 175)  # gray prongs
        frames.append(img.transpose(2, 0, 1))
    frames = np.stack(frames)
    demo_of = np.zeros(len(frames), int)
    m = moving_masks(frames, demo_of)
    assert m[:, 28:36].sum() == 0  # the target is never the object
    for k, x in enumerate(range(2, 22, 2)):
        assert m[k, 6:14, x + 1:x + 5].all() and m[k].sum() == 6 * 6 + 2 * 4  # body and prongs
    again = moving_masks(np.concatenate([frames, frames]), np.repeat([0, 1], len(frames)))  # per demo
    assert (again[len(frames):] == m).all()


def test_displace_moves_the_object_and_fills_its_old_place():
    f = _scene()
    m = torch.from_numpy(object_masks(f, (RED, BLUE)))
    out = displace(torch.from_numpy(f), m, np.array([[0, 5]]))[0].numpy()
    assert (out[:, 12:20, 19:29] == f[0][:, 12:20, 14:24]).all()  # moved 5 px right
    assert (out[:, 12:20, 14:19] == FOCUS_FILL).all()  # uncovered: fill
    assert (out[:, 20:30] == f[0][:, 20:30]).all()  # the target stays
    up = displace(torch.from_numpy(f), m, np.array([[4, 0]]))[0].numpy()
    assert (up[:, 20:24, 14:24] == f[0][:, 12:16, 14:24]).all()  # moved down over the target


def test_a_move_past_the_edge_carries_the_object_out_of_the_input():
    """Reaches past about half the side: the far copy shows the object cut by the edge, or not at all."""
    f = _scene()
    m = torch.from_numpy(object_masks(f, (RED, BLUE)))
    part, gone = (displace(torch.from_numpy(f), m, np.array([[0, dx]]))[0].numpy()[None] for dx in (20, 40))
    assert 0 < object_masks(part, (RED, BLUE))[0].sum() < m.sum()
    assert object_masks(gone, (RED, BLUE))[0].sum() == 0 and (gone[0][:, 20:30, 10:30] == f[0][:, 20:30, 10:30]).all()


def test_displace_scales_the_object_about_its_centre():
    f = _scene()
    m = torch.from_numpy(object_masks(f, (RED, BLUE)))
    big = displace(torch.from_numpy(f), m, np.zeros((1, 2)), np.array([2.0]))[0]
    grown = torch.from_numpy(object_masks(big.numpy()[None], (RED, BLUE)))[0]
    assert 3.0 <= grown.sum() / m.sum() <= 5.0  # twice the side: about four times the area
    ys, xs = torch.nonzero(grown, as_tuple=True)
    assert abs(ys.float().mean() - 15.5) < 1.0 and abs(xs.float().mean() - 18.5) < 1.0  # same centre


def test_far_moves_are_twice_the_near_ones_and_never_nothing():
    (near, kn), (far, kf) = sample_moves(500, 12.0, 1.3, np.random.default_rng(0))
    rn, rf = np.linalg.norm(near, axis=1), np.linalg.norm(far, axis=1)
    assert not ((rn < 0.5) & (np.abs(np.log(kn)) < 0.03)).any()
    assert rn.max() <= 6.6 and rf.max() <= 12.6 and np.all(rf >= 2 * rn - 1.5)
    assert np.allclose(np.log(kf), 2 * np.log(kn)) and np.abs(np.log(kf)).max() <= np.log(1.3) + 1e-9


def test_a_lower_ratio_brings_near_moves_up_to_the_far_ones_and_the_default_stream_is_kept():
    (near, kn), (far, kf) = sample_moves(2000, 40.0, 1.4, np.random.default_rng(1), min_ratio=1.2)
    rn, rf = np.linalg.norm(near, axis=1), np.linalg.norm(far, axis=1)
    big = rf >= 20  # rounding to whole pixels blurs the ratio of short moves
    ratio = rf[big] / rn[big]
    assert ratio.min() >= 1.2 - 0.1 and ratio.max() <= 2.0 + 0.1 and np.median(ratio) < 1.75
    assert rf.max() <= 40.6 and np.all(rn <= rf + 1e-9)
    assert np.all(np.abs(np.log(kn)) <= np.abs(np.log(kf)) + 1e-9)  # the near copy is scaled less
    # the default (exactly twice) draws what the sampler drew before the ratio existed
    (near, kn), (far, kf) = sample_moves(50, 12.0, 1.3, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    angle, r, log_k = rng.uniform(0, 2 * np.pi, 50), rng.uniform(0.0, 6.0, 50), rng.uniform(-0.5, 0.5, 50) * np.log(1.3)
    r[(r < 1.0) & (np.abs(log_k) < 0.03)] = 1.0
    unit = np.stack([np.sin(angle), np.cos(angle)], 1)
    assert np.array_equal(near, np.rint(unit * r[:, None])) and np.array_equal(far, np.rint(unit * 2 * r[:, None]))
    assert np.allclose(kn, np.exp(log_k)) and np.allclose(kf, np.exp(2 * log_k))


def test_colour_masks_find_the_object_in_a_whole_frame():
    from services.reward.preprocess import colour_masks

    f = _scene()
    f[0, :, :, :8] = 60  # a dark static edge of the scene, not the fill: whole frames keep everything
    m = colour_masks(f, RED)[0]
    assert m[12:20, 14:24].all() and m.sum() == 80  # the object only, not the target or the scene
    assert colour_masks(f[:0], RED).shape == (0, 40, 40)


def test_moves_reach_per_move_when_given_one_reach_each():
    """--goal-reach-far: each move draws within its own reach (far copies up to that reach, never past it)."""
    reach = np.where(np.arange(2000) % 2 == 0, 20.0, 80.0)
    (near, _), (far, _) = sample_moves(2000, reach, 1.0, np.random.default_rng(4))
    dist = np.linalg.norm(far, axis=1)
    assert dist[reach == 20.0].max() <= 20.0 + 1 and dist[reach == 80.0].max() > 60.0
    assert np.all(np.linalg.norm(near, axis=1) <= dist + 1e-9)


def test_a_copy_behind_the_target_is_covered_by_it():
    """--goal-behind: moved down into the target, the object in front covers the target's top rows;
    behind it, the target covers the object, and only the object's rows above the target show."""
    f = np.concatenate([_scene()] * 2)
    m = torch.from_numpy(object_masks(f, (RED, BLUE)))
    moves = np.array([[4, 0], [4, 0]])
    front, back = displace(torch.from_numpy(f), m, moves, behind=np.array([False, True])).numpy()
    assert (front[:, 20:24, 14:24] == f[0][:, 12:16, 14:24]).all()  # the object over the target
    assert (back[:, 20:24, 14:24] == f[0][:, 20:24, 14:24]).all()  # the target over the object
    assert (back[:, 16:20, 14:24] == f[0][:, 12:16, 14:24]).all()  # the object's top, above the target
    assert object_masks(back[None], (RED, BLUE))[0].sum() == 4 * 10


def _approach(steps=8, size=40):
    """A demo whose object comes down-left onto the target from the top right, one frame per step."""
    frames = []
    for t in range(steps):
        img = np.full((size, size, 3), FOCUS_FILL, np.uint8)
        img[24:34, 6:22] = (31, 82, 217)  # target
        y, x = 6 + 2 * t, 26 - 2 * t  # ends at rows 20..25, cols 12..17: in front of the target's top
        img[y:y + 6, x:x + 6] = (160, 22, 18)
        frames.append(img.transpose(2, 0, 1))
    return np.stack(frames)


def test_away_frames_point_away_from_where_the_demo_ends_and_skip_those_touching_the_target():
    from tools.train.dataset import Demo
    from tools.train.trainer import _Pool

    frames = _approach()
    demo = Demo("d", "d.mp4", "0", frames, np.linspace(0, 1, len(frames)), False)
    pool = _Pool([demo], 2, (1,), need_back=False, focus=True)
    pool.set_goal_frames([demo], 1, lambda idx: object_masks(pool.frames.numpy()[idx], (RED, BLUE)))
    pool.set_away_frames(object_masks(pool.frames.numpy(), (RED, BLUE)))
    # the last frames rest on the target (or are the end itself); the early ones lie up and right of it
    assert list(pool.away_idx) == list(range(len(frames) - 2))  # the last two touch the target
    assert np.allclose(pool.away_dir, np.array([-1.0, 1.0]) / np.sqrt(2), atol=1e-6)  # (dy, dx): up and right
    assert pool.away_masks.shape == (len(pool.away_idx), 40, 40)
    moved = displace(pool.frames[torch.as_tensor(pool.away_idx)], pool.away_masks,
                     np.rint(pool.away_dir * 4))
    before = object_masks(pool.frames[torch.as_tensor(pool.away_idx)].numpy(), (RED, BLUE))
    after = object_masks(moved.numpy(), (RED, BLUE))
    end_y, end_x = 22.5, 14.5
    for b, a in zip(before, after, strict=True):
        d0 = np.hypot(*(np.argwhere(b).mean(0) - (end_y, end_x)))
        if a.any():  # not carried out of the input
            assert np.hypot(*(np.argwhere(a).mean(0) - (end_y, end_x))) > d0 + 3
