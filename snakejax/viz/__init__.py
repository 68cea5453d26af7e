"""Pictures of scored rollouts: side views, GIFs, learning curves."""
