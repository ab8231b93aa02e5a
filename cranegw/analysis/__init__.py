"""Analysis: offline simulation, replay of logs (with a rerun through a real gateway), and plots."""
