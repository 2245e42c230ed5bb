"""A random policy in the Gymnasium environment beside the ``paper`` memory, on the same
placements (run: ``python -m tools.bench.gym``; the figures of docs/gym.md).

* **random**: :class:`sim_twin.gym.TwinGraspEnv` with ``action_space.sample()`` at every
  step (the trigger is above 0 half the time, so it grasps within a few steps);
* **random walk**: random joint steps with the trigger held off, then a grasp at the
  last step the episode allows (``max_steps``);
* **paper**: ``rvm2 campaign --strategies paper --backend inprocess`` (the grasp
  controller with the paper's knowledge base, learning as it goes) on the same seed,
  hence the same placements: trial *i* places the object with ``default_rng([seed, i])``
  after the arm reached the ready pose, as the environment's episode *i* does.

Per policy: trials, successes, the mean joint motions before the grasp (environment
steps; the controller's approach and test motions), and the mean simulated seconds per
trial; for the memory also its first and last ``WINDOW`` trials (it learns).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence

import numpy as np

from sim_twin.gym import MAX_STEPS, TwinGraspEnv
from tools.campaign.run import CampaignConfig, run_strategy

#: Trials at the start and end of the memory's run reported apart (it learns in between).
WINDOW = 20


def _row(name: str, success: Sequence[bool], motions: Sequence[float], seconds: Sequence[float],
         wall: float | None) -> str:
    n = len(success)
    return (f"| {name} | {n} | {sum(success)} ({sum(success) / n:.0%}) | {statistics.fmean(motions):.1f} | "
            f"{statistics.fmean(seconds):.1f} | {'-' if wall is None else f'{wall:.1f}'} |")


def run_env(policy: Callable[[TwinGraspEnv, int], np.ndarray], trials: int, seed: int,
            max_steps: int) -> tuple[list[bool], list[float], list[float], float]:
    """Episodes 1..trials of ``policy(env, step)``: successes, joint motions before the
    grasp, simulated seconds, wall seconds."""
    env = TwinGraspEnv(seed=seed, max_steps=max_steps)
    env.action_space.seed(seed)
    success, motions, seconds = [], [], []
    t0 = time.perf_counter()
    try:
        for i in range(trials):
            env.reset(seed=seed if i == 0 else None)
            done, info, reward = False, {}, 0.0
            while not done:
                _, reward, terminated, truncated, info = env.step(policy(env, env.steps + 1))
                done = terminated or truncated
            success.append(reward > 0)
            motions.append(env.steps - (1 if info.get("grasped") is not None else 0))
            seconds.append(info["sim_seconds"])
    finally:
        env.close()
    return success, motions, seconds, time.perf_counter() - t0


def random_policy(env: TwinGraspEnv, step: int) -> np.ndarray:
    return env.action_space.sample()


def random_walk(env: TwinGraspEnv, step: int) -> np.ndarray:
    a = env.action_space.sample()
    a[3] = 1.0 if step >= env.max_steps else -1.0
    return a


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="trials per policy (default 200)")
    ap.add_argument("--seed", type=int, default=1, help="the campaign seed of the placements (default 1)")
    ap.add_argument("--max-steps", type=int, default=MAX_STEPS, help=f"steps per episode (default {MAX_STEPS})")
    args = ap.parse_args(argv)
    print(f"{args.trials} trials per policy, placements of rvm2 campaign --seed {args.seed}, geometric cameras, "
          f"in-process twin, max {args.max_steps} steps per episode\n")
    print("| policy | trials | grasped | joint motions before the grasp | sim s per trial | wall s |")
    print("|---|---|---|---|---|---|")
    for name, policy in (("random (action_space.sample())", random_policy), ("random walk, grasp at the last step", random_walk)):
        s, m, sec, wall = run_env(policy, args.trials, args.seed, args.max_steps)
        print(_row(name, s, m, sec, wall))
    cfg = CampaignConfig(trials=args.trials, strategies=("paper",), seed=args.seed, backend="inprocess", workers=1)
    t0 = time.perf_counter()
    recs = run_strategy(cfg, "paper").records
    wall = time.perf_counter() - t0
    for name, part in (("paper memory", recs), (f"paper memory, trials 1-{WINDOW}", recs[:WINDOW]),
                       (f"paper memory, trials {len(recs) - WINDOW + 1}-{len(recs)}", recs[-WINDOW:])):
        print(_row(name, [r.success for r in part], [r.approach_motions + r.test_motions for r in part],
                   [r.sim_seconds for r in part], wall if part is recs else None))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
