"""Physical quantities derived from the model's motion (torques, bearing forces, stresses)."""
