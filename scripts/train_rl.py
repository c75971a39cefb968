"""Train stable-baselines3 agents on the forest with and without the safety filter (``sos-nav train``).

See :mod:`sos_nav.train` for the options; ``python scripts/train_rl.py --help`` lists them.
"""

from sos_nav.train import main

if __name__ == "__main__":
    main()
