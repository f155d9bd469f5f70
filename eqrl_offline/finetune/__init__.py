"""RL fine-tuning of the built-in flow policy's own weights (the paper's NOISE and SDE baselines): ``eqrl finetune``."""
