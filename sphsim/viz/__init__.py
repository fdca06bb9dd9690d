"""Pictures of a run read back from its file: movies and stills off-screen (render)."""
