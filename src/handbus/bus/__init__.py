"""handbus/bus."""
