"""
The Pipeline's own cost per frame, without the bag: what the replay spends around the solver.

Feeds a precomputed h36m17 walk (1 px noise, a camera_info, a depth and a keypoints frame per
frame, as the replay does) to ``Pipeline`` and times it per frame; then the solver alone on the
observations the pipeline built; the difference is the pipeline's share. ``--profile`` prints
a cProfile listing of the pipeline run.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/replay_pipeline_cost.py [FRAMES] [--method M]
[--profile]`` (with the package to measure on PYTHONPATH).
"""

import argparse
import cProfile
import pstats
import sys
import time


def main() -> int:
    """Print µs/frame of the pipeline with its solver, the solver alone, and the difference."""
    from jointed_motion_ros.parameters import config_from_values
    from jointed_motion_ros.pipeline import Pipeline
    from jointed_motion_ros.skeleton import load_skeleton
    from jointed_motion_ros.tools.synthetic import default_camera, HUMAN_LENGTHS_H36M, make_motion
    from jointed_motion_ros.tools.synthetic import observe
    parser = argparse.ArgumentParser()
    parser.add_argument('frames', nargs='?', type=int, default=20000)
    parser.add_argument('--method', default='seed')
    parser.add_argument('--profile', action='store_true')
    args = parser.parse_args()
    skeleton = load_skeleton('h36m17')
    joints = make_motion(skeleton, HUMAN_LENGTHS_H36M, args.frames, motion='mixed', seed=1)
    info, camera = default_camera(1280, 720, 1100.0)
    pixels, confidences, depths = observe(camera, joints, noise_px=1.0, seed=1,
                                          reference=skeleton)
    stamps = [1_000_000_000_000 + t * 33_333_333 for t in range(args.frames)]
    frames = [(stamps[t], pixels[t].copy(), confidences[t].copy(), float(depths[t]))
              for t in range(args.frames)]
    pipeline = Pipeline(config_from_values({'method': args.method, 'state_file': ''}))
    observations = []
    solve = pipeline.solver.solve

    def recording(observation):
        observations.append(observation)
        return solve(observation)
    pipeline.solver.solve = recording  # keep the observations for the solver-alone run
    profiler = cProfile.Profile() if args.profile else None
    if profiler:
        profiler.enable()
    started = time.process_time()
    solved = 0
    for stamp, frame_pixels, frame_confidences, depth in frames:
        pipeline.on_camera_info(info)
        solved += len(pipeline.on_depth(stamp, depth, stamp))
        solved += len(pipeline.on_keypoints(stamp, 'camera_optical_frame', frame_pixels,
                                            frame_confidences, stamp))
    total = time.process_time() - started
    if profiler:
        profiler.disable()
        pstats.Stats(profiler, stream=sys.stdout).sort_stats('tottime').print_stats(25)
    assert solved == args.frames, solved
    pipeline.solver.solve = solve
    pipeline.solver.reset()
    started = time.process_time()
    for observation in observations:
        solve(observation)
    alone = time.process_time() - started
    per = 1e6 / args.frames
    print(f'{args.method}: pipeline with solver {total * per:.1f} µs/frame, solver alone '
          f'{alone * per:.1f}, pipeline share {(total - alone) * per:.1f} µs/frame '
          f'(CPU time, {args.frames} frames)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
