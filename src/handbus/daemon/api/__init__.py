"""hand-daemon's MQTT API: topics (topics.py) and message schemas."""
