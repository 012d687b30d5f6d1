"""The vehicle loop: the gateway (bus -> corners -> bus), the compiled frame path, the
sensor plausibility rules and the service manager's notifications."""
