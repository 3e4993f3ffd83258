"""pymunk-fair: fair multi-agent navigation on a pymunk world."""
