"""Training: data, the MIMO design module, the detector, evaluation and experiments."""
