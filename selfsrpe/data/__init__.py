"""What estimators and trainers share on the way from observations to the network: point-cloud
hygiene (``clouds``) and instance batching (``batching``)."""
