"""The pre-trained generalist policy: a conditional 1-D U-Net over action chunks,
trained by DDPM/DDIM or flow matching on the simulated robot dataset.

The policy knows nothing of robots or the simulator: observations and actions are
vectors, prompts are strings.
"""
