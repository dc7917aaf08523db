"""Agents: vehicles (IDM, junction reservations, MOBIL-gated lane changes), pedestrians, parked cars and clutter."""
