"""ballbot-lab: reproduce and extend the experiments of a PhD thesis on RL for humanoid ballbots."""

__version__ = "0.2.0"
