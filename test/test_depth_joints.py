"""Every joint's depth sample as evidence (depth_image_joint_evidence), behaviour tests."""

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.depth_source import GroundPlane
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers import depth_evidence, make_solver
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.tools import synthetic, synthetic_depth
import numpy as np
import pytest

SKELETON = load_skeleton('h36m17')
LENGTHS = np.array(synthetic.HUMAN_LENGTHS_H36M)
WIDTH, HEIGHT, F = 320, 240, 290.0
INFO = CameraInfoData(width=WIDTH, height=HEIGHT, distortion_model='plumb_bob', d=(0.0,) * 5,
                      k=(F, 0.0, 159.5, 0.0, F, 119.5, 0.0, 0.0, 1.0),
                      r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                      p=(F, 0.0, 159.5, 0.0, 0.0, F, 119.5, 0.0, 0.0, 0.0, 1.0, 0.0))
CAMERA = CameraModel.from_camera_info(INFO)
FPS = 30.0


def clip(motion: str = 'walk', frames: int = 120, distance: float = 3.5, seed: int = 3):
    """Return truth, keypoints and spoilt depth images (noise 0.003 z^2, 3 % holes)."""
    truth = synthetic.make_motion(SKELETON, LENGTHS, frames, fps=FPS, motion=motion,
                                  distance=distance, seed=seed)
    pixels, confidences, _ = synthetic.observe(CAMERA, truth, noise_px=1.0, seed=seed)
    renderer = synthetic_depth.DepthRenderer(CAMERA, WIDTH, HEIGHT,
                                             floor=GroundPlane(synthetic.CAMERA_HEIGHT))
    rng = np.random.default_rng(seed)
    images = [synthetic_depth.add_holes(synthetic_depth.add_depth_noise(
        renderer.render(SKELETON, frame), 0.003, rng), 0.03, rng) for frame in truth]
    return truth, pixels, confidences, images


def run(pixels, confidences, images, evidence: bool) -> np.ndarray:
    """Return the (T, J, 3) joints the pipeline solves (NaN where unplaced)."""
    pipeline = Pipeline(PipelineConfig(reference_depth_source='depth_image',
                                       depth_image_joint_evidence=evidence))
    pipeline.on_camera_info(INFO)
    out = np.full((len(images), SKELETON.num_joints, 3), np.nan)
    for t, image in enumerate(images):
        stamp = int(round((t + 1) * 1e9 / FPS))
        pipeline.on_depth_image(stamp, 'camera', **synthetic_depth.image_fields(image))
        for result in pipeline.on_keypoints(stamp, 'camera', pixels[t], confidences[t]):
            out[t] = result.joints
    return out


def lookup(pixels: np.ndarray, image: np.ndarray, push: float) -> np.ndarray:
    """Return (J, 3): the depth pixel at each keypoint back-projected, ``push`` deeper."""
    _, directions = CAMERA.rays(pixels, 1.0)
    cols = np.clip(np.floor(pixels[:, 0] + 0.5).astype(int), 0, WIDTH - 1)
    rows = np.clip(np.floor(pixels[:, 1] + 0.5).astype(int), 0, HEIGHT - 1)
    return directions * (image[rows, cols] + push)[:, None]


def wrong_share(joints: np.ndarray, truth: np.ndarray, side_on: float = 0.08) -> float:
    """Return the share of parts (clearly off side-on) placed on the wrong side."""
    true = synthetic.reflection_gaps(SKELETON, truth)
    placed = synthetic.reflection_gaps(SKELETON, joints)
    counted = np.isfinite(placed) & (np.abs(true) > side_on)
    return float(np.sum(counted & (np.sign(placed) != np.sign(true))) / counted.sum())


def mpjpe(joints: np.ndarray, truth: np.ndarray) -> float:
    """Return the mean joint error (m) over the placed joints."""
    return float(np.nanmean(np.linalg.norm(joints - truth, axis=-1)))


@pytest.mark.parametrize('motion', ['walk', 'wave'])
def test_evidence_fixes_reflections_and_beats_the_lookup(motion):
    """
    Means over three clips: one clip's wrong share swings with how its tracks start.

    (A walk whose torso starts on its mirror keeps it for about a second: 17 % of its parts
    wrong after the first second, where its neighbours have 3 %.)
    """
    figures = []
    for seed in (3, 4, 5):
        truth, pixels, confidences, images = clip(motion, seed=seed)
        before = run(pixels, confidences, images, evidence=False)
        after = run(pixels, confidences, images, evidence=True)
        looked = np.stack([lookup(p, image, 0.0) for p, image in zip(pixels, images)])
        skip = 30  # the first second: lengths still unknown
        assert np.isfinite(after).all()  # every joint placed
        figures.append([wrong_share(after[skip:], truth[skip:]),
                        wrong_share(before[skip:], truth[skip:]), mpjpe(after, truth),
                        mpjpe(before, truth), mpjpe(looked, truth)])
    wrong_after, wrong_before, error_after, error_before, error_looked = np.mean(figures, 0)
    assert wrong_after < 0.1   # not yet near zero: see README
    # the pose prior alone already gets most sides right; the samples never make them worse
    assert wrong_after <= wrong_before
    assert error_after < error_looked
    assert error_after < 0.6 * error_before


def solve_sequence(truth: np.ndarray, samples, noise_px: float = 0.5) -> np.ndarray:
    """Solve known rays with the robust solver; ``samples(t)`` gives joint_depths or None."""
    solver = make_solver('robust', SKELETON)
    pixels, confidences, depths = synthetic.observe(CAMERA, truth, noise_px=noise_px, seed=5)
    out = []
    for t in range(len(truth)):
        origins, directions = CAMERA.rays(pixels[t], depths[t])
        obs = FrameObservation(origins, directions, float(depths[t]), confidences[t],
                               int((t + 1) * 1e9 / FPS), joint_depths=samples(t))
        out.append(solver.solve(obs).joints)
    return np.array(out)


def test_a_hidden_joint_is_not_pulled_to_its_occluder():
    truth = synthetic.make_motion(SKELETON, LENGTHS, 120, fps=FPS, motion='walk',
                                  distance=3.5, seed=2)
    radii, _ = depth_evidence.joint_radii(SKELETON.joint_names)
    wrist = SKELETON.joint_names.index('l_wrist')

    def samples(hidden: bool):
        def at(t):
            seen = truth[t, :, 2] - radii
            seen[wrist] = truth[t, wrist, 2] - 0.45 if hidden else np.nan
            return seen
        return at

    hidden = solve_sequence(truth, samples(True))[30:, wrist, 2]
    hole = solve_sequence(truth, samples(False))[30:, wrist, 2]
    occluder = truth[30:, wrist, 2] - 0.45
    assert np.median(np.abs(hidden - truth[30:, wrist, 2])) < 0.1
    assert np.median(hidden - occluder) > 0.35
    # an occluder in front says little more than a hole (only: not in front of it), so the
    # wrist is not drawn to it
    assert np.median(np.abs(hidden - hole)) < 0.02


def arm_pose(wrist_z=None) -> np.ndarray:
    """Return h36m17 joints (a person 3.5 m away), the left wrist moved to ``wrist_z``."""
    joints = synthetic.make_motion(SKELETON, LENGTHS, 1, fps=FPS, motion='walk',
                                   distance=3.5, seed=2)[0]
    if wrist_z is not None:
        wrist = SKELETON.joint_names.index('l_wrist')
        joints[wrist] *= wrist_z / joints[wrist, 2]   # along its ray
    return joints


def test_place_puts_seen_joints_at_their_samples_and_leaves_hidden_ones():
    radii, _ = depth_evidence.joint_radii(SKELETON.joint_names)
    wrist = SKELETON.joint_names.index('l_wrist')
    truth = arm_pose(3.6)
    directions = truth / truth[:, 2:3]
    chain = truth.copy()
    chain[:, 2] += 0.08                          # the chain 8 cm too deep everywhere
    chain[:, :2] = directions[:, :2] * chain[:, 2:3]
    samples = truth[:, 2] - radii
    out = depth_evidence.place(chain, directions, samples, SKELETON)
    np.testing.assert_allclose(out[:, 2], truth[:, 2], atol=1e-9)   # every joint seen
    np.testing.assert_allclose(out[:, :2] / out[:, 2:3], directions[:, :2])   # on its ray
    # the torso between the camera and the wrist: the sample is the torso's, not the wrist's
    thorax = SKELETON.joint_names.index('thorax')
    spine = SKELETON.joint_names.index('spine')
    hidden = chain.copy()
    centre = 0.5 * (hidden[thorax] + hidden[spine])
    hidden[wrist] = centre * (centre[2] + 0.3) / centre[2]   # 30 cm behind the chest
    rays = hidden / hidden[:, 2:3]
    occluded = depth_evidence.occluder_depths(hidden, rays, np.asarray(SKELETON.part_start),
                                              np.asarray(SKELETON.part_end),
                                              radii[np.asarray(SKELETON.part_end)])
    assert occluded[wrist] < centre[2]           # the torso's surface, in front of the wrist
    samples = hidden[:, 2] - radii
    samples[wrist] = occluded[wrist]
    out = depth_evidence.place(hidden, rays, samples, SKELETON)
    assert out[wrist, 2] == pytest.approx(hidden[wrist, 2])


def test_place_is_not_drawn_to_a_foreign_occluder_nor_to_the_background():
    radii, _ = depth_evidence.joint_radii(SKELETON.joint_names)
    wrist = SKELETON.joint_names.index('l_wrist')
    joints = arm_pose(None)
    rays = joints / joints[:, 2:3]
    samples = joints[:, 2] - radii
    samples[wrist] = joints[wrist, 2] - 0.6      # a table in front: the length cannot fit
    out = depth_evidence.place(joints, rays, samples, SKELETON)
    assert out[wrist, 2] == pytest.approx(joints[wrist, 2])
    samples[wrist] = joints[wrist, 2] + 2.0      # the floor past a thin limb's edge
    out = depth_evidence.place(joints, rays, samples, SKELETON)
    assert out[wrist, 2] == pytest.approx(joints[wrist, 2])
    samples[:] = np.nan                          # holes: nothing moves
    np.testing.assert_array_equal(depth_evidence.place(joints, rays, samples, SKELETON),
                                  joints)


def test_all_holes_solve_as_without_samples():
    truth = synthetic.make_motion(SKELETON, LENGTHS, 40, fps=FPS, motion='wave', seed=4)
    holes = np.full(SKELETON.num_joints, np.nan)
    with_holes = solve_sequence(truth, lambda t: holes)
    without = solve_sequence(truth, lambda t: None)
    assert np.isfinite(with_holes).all()
    np.testing.assert_array_equal(with_holes, without)


def test_a_frame_whose_joint_windows_are_all_holes_still_solves():
    truth = synthetic.make_motion(SKELETON, LENGTHS, 10, fps=FPS, motion='walk', seed=1)
    pixels, confidences, _ = synthetic.observe(CAMERA, truth, noise_px=0.0)
    renderer = synthetic_depth.DepthRenderer(CAMERA, WIDTH, HEIGHT)
    images = []
    for t, frame in enumerate(truth):
        image = renderer.render(SKELETON, frame)
        if t == 5:  # holes everywhere but the reference's window
            centre = pixels[t, SKELETON.reference]
            keep = image.copy()
            image = np.full_like(image, np.nan)
            rows, cols = int(round(centre[1])), int(round(centre[0]))
            image[rows - 2:rows + 3, cols - 2:cols + 3] = keep[rows - 2:rows + 3,
                                                               cols - 2:cols + 3]
        images.append(image)
    joints = run(pixels, confidences, images, evidence=True)
    assert np.isfinite(joints).all()


def test_a_frame_without_its_reference_joint_still_places_the_seen_joints():
    truth, pixels, confidences, images = clip(frames=40)
    pixels, confidences = pixels.copy(), confidences.copy()
    pixels[30:, SKELETON.reference] = np.nan  # the pelvis leaves the image
    confidences[30:, SKELETON.reference] = 0.0
    pipeline = Pipeline(PipelineConfig(reference_depth_source='depth_image'))
    pipeline.on_camera_info(INFO)
    published = {}
    for t, image in enumerate(images):
        stamp = int(round((t + 1) * 1e9 / FPS))
        pipeline.on_depth_image(stamp, 'camera', **synthetic_depth.image_fields(image))
        for result in pipeline.on_keypoints(stamp, 'camera', pixels[t], confidences[t]):
            published[t] = result
        if t == 29:
            lengths = pipeline.solver.lengths.copy()
    assert sorted(published) == list(range(40))
    assert pipeline.counters['frames_depth_only'] == 10
    np.testing.assert_array_equal(pipeline.solver.lengths, lengths)  # nothing learned
    for t in range(30, 40):
        joints = published[t].joints
        assert np.isnan(joints[SKELETON.reference]).all()
        seen = np.isfinite(joints[:, 0])
        assert seen.sum() >= 12
        error = np.linalg.norm(joints[seen] - truth[t][seen], axis=1)
        assert np.median(error) < 0.08
    off = Pipeline(PipelineConfig(reference_depth_source='depth_image',
                                  depth_image_joint_evidence=False))
    off.on_camera_info(INFO)
    off.on_depth_image(1, 'camera', **synthetic_depth.image_fields(images[35]))
    assert off.on_keypoints(1, 'camera', pixels[35], confidences[35]) == []
    assert off.counters['dropped_reference_missing'] == 1
