"""Training's package side: what train/ppo.py and train/imitate.py share.

- :mod:`~hierzoo.training.collector`: where episodes start, one env played cycle by cycle
  (reward shaping included), PPO's rollout workers;
- :mod:`~hierzoo.training.imitation`: imitation's teacher-labelled episodes, in pool workers;
- :mod:`~hierzoo.training.checkpoints`: resuming a run, ``--init-from``, RNG states;
- :mod:`~hierzoo.training.logging`: TensorBoard scalars and ``progress.csv``;
- :mod:`~hierzoo.training.validation`: learning curves on a fixed validation set;
- :mod:`~hierzoo.training.cli`: the scripts' dataclass-to-argparse command line.
"""
