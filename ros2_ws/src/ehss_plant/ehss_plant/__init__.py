"""EHSS plant model (servo valve, double-rod cylinder, vibrator-ground load) and the plant node."""
