"""flightlink."""
