"""Training, export, quantisation and evaluation of the project's scene-graph model (needs the ``train`` extra)."""
