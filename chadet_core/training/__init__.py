"""Training: the trainer, its losses, view synthesis (warping) and augmentation."""
