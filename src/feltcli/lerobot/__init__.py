"""The LeRobot v3.0 dataset format: its layout (``layout``: paths, info, tasks, a dataset on disk),
feature names (``names``), data columns (``arrow``), frames decoded by timestamp (``video_decoding``,
prepared by ``frame_prep``) and encoded (``video_encoding``); ``format`` re-exports them all.
Feature statistics (``stats``), a dataset read like a replay buffer (``store``), ``felt export
lerobot`` (``export``) and opening either format for reading (``readers``)."""
