"""Fleet learning over a sequence of traverses of one route."""
