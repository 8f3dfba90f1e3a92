"""A real-robot-style loop: one action at a time, a noisy reward, the optimiser saved after every episode.

Run ``python examples/robot_loop.py`` (~3 s, 300 episodes). On a robot, each episode takes seconds to
minutes and the session may end at any time (battery, a human, a crash). So the loop

1. asks the versatile optimiser for a batch of N actions and hands the robot one at a time (``ask(1)``
   per episode works too: every evaluation it needs is a row of an ask),
2. waits for the episode's reward (here a simulated robot: the via-point task plus Gaussian noise),
3. after *every* episode writes one file — the optimiser (with its pending ask and random generator) plus
   the rewards of the current batch so far — atomically (temp file, fsync, rename; ``hireps.io``, no
   pickle), and tells the whole batch when its last reward is in.

Stop it at any moment (Ctrl-C, ``kill -9``, or ``--stop-after K`` to end this session after K episodes) and
run the same command again: it continues from the file, at the next episode. With the simulated robot the
resumed run ends bit-identical to an uninterrupted one, because the optimiser's state is saved whole and the
simulated noise of episode e comes from ``SeedSequence([seed, e])``, not from a generator that would have to
be saved too. A real robot's noise is of course not repeatable.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hireps import VersatileHiREPS
from hireps.io import from_arrays, read_npz, to_arrays, write_npz_atomic
from hireps.tasks import ViaPoint

Array = NDArray[np.float64]


class SimulatedRobot:
    """Stands in for the robot: runs one movement (10 DMP weights) and reports its reward, with noise."""

    def __init__(self, noise_std: float = 5.0, seed: int = 0) -> None:
        self.task, self.noise_std, self.seed = ViaPoint(), noise_std, seed

    def run_episode(self, action: Array, episode: int) -> float:
        noise = np.random.default_rng([self.seed, episode]).standard_normal()
        return float(self.task.evaluate(action[None])[0] + self.noise_std * noise)


def new_optimiser(task: ViaPoint, seed: int) -> VersatileHiREPS:
    return VersatileHiREPS(task.action_dim, init_mean=task.init_mean, init_cov=task.init_cov, rng=seed)


def save(path: Path, opt: VersatileHiREPS, batch: Array, rewards: list[float], episode: int) -> None:
    arrays = {f"opt/{k}": v for k, v in to_arrays(opt).items()}
    arrays["loop/batch"], arrays["loop/rewards"] = batch, np.array(rewards, dtype=np.float64)
    arrays["loop/episode"] = np.array(episode, dtype=np.int64)
    write_npz_atomic(path, arrays)


def load(path: Path) -> tuple[VersatileHiREPS, Array, list[float], int]:
    arrays = read_npz(path)
    opt = from_arrays({k[4:]: v for k, v in arrays.items() if k.startswith("opt/")})
    if not isinstance(opt, VersatileHiREPS):
        raise ValueError(f"{path} holds no optimiser")
    return opt, arrays["loop/batch"], arrays["loop/rewards"].tolist(), int(arrays["loop/episode"])


def main(argv: list[str] | None = None) -> VersatileHiREPS:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--state", type=Path, default=Path("robot_state.npz"), help="the file to resume from")
    parser.add_argument("--episodes", type=int, default=300, help="episodes in all, over every session")
    parser.add_argument("--batch", type=int, default=15, help="actions per iteration N")
    parser.add_argument("--stop-after", type=int, default=None, help="end this session after K episodes")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    robot = SimulatedRobot(seed=args.seed)
    if args.state.exists():
        opt, batch, rewards, episode = load(args.state)
        print(f"resumed at episode {episode} from {args.state}")
    else:
        opt, batch, rewards, episode = new_optimiser(robot.task, args.seed), np.zeros((0, 10)), [], 0
    session = 0
    while episode < args.episodes and (args.stop_after is None or session < args.stop_after):
        if len(rewards) == len(batch):  # the batch is done (or there is none yet): ask for the next
            batch, rewards = opt.ask(args.batch), []
        rewards.append(robot.run_episode(batch[len(rewards)], episode))  # waits for the robot
        episode, session = episode + 1, session + 1
        if len(rewards) == len(batch):
            info = opt.tell(batch, np.array(rewards))
            print(f"episode {episode}: update {len(opt.history_)}, mean reward {info.mean_reward:.1f}")
        save(args.state, opt, batch, rewards, episode)
    if episode < args.episodes:
        print(f"stopped after episode {episode}; run again to continue")
        return opt
    task, solutions = robot.task, opt.solutions_
    for mode, r in zip(task.mode_of(solutions), task.evaluate(solutions), strict=True):
        print(f"solution in mode {mode}: noise-free reward {r:.1f}")
    return opt


if __name__ == "__main__":
    main()
