"""Looking at the data: `felt view` (an episode as a video or a contact sheet), the tactile quality
checks of `felt inspect --content`, and `felt select` (chosen episodes into a new store)."""
