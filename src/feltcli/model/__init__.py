"""The FELT generator: the frozen encoder, the dual-branch decoder, its losses, checkpoints, and the
online prediction API (``inference.TactileGenerator``)."""
