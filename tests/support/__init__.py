"""Helpers the tests share (clients, scripts, SITL launchers, port pickers, flights); no tests."""
