"""The LeRobot v3.0 dataset format: its layout (``format``), feature statistics (``stats``), a dataset
read like a replay buffer (``store``), ``felt export lerobot`` (``export``) and opening either format
for reading (``readers``)."""
