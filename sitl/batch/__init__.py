"""The batch simulator: many formations in parallel, compiled, with a perfect network."""
