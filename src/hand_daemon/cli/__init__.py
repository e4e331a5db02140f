"""handctl and the other command-line tools of hand_daemon."""
