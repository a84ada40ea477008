"""rl-baselines3-zoo's trainer with T-GRPO and the armait envs registered.

    python train.py --algo tgrpo --env armait/UavDataCollection-v0      # config: zoo_configs/tgrpo.yml
    python train.py --algo ppo --env armait/UavMec-v0 -n 20000          # baselines: zoo_configs/<algo>.yml
    python train.py --algo tgrpo --env armait/UavMec-v0 -optimize --n-trials 20 --storage postgresql://host/db

Every rl-zoo option works (``python train.py --help``). The same as ``armait train``; see docs/training.md.
"""

import sys

from armait.zoo.experiment import run_train

if __name__ == "__main__":  # needed: SubprocVecEnv starts its workers with forkserver/spawn
    try:
        sys.exit(run_train(sys.argv[1:]))
    except ValueError as error:  # a bad config or option: say which, without a traceback
        print(f"train.py: error: {error}", file=sys.stderr)
        sys.exit(2)
