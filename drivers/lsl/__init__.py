"""The Lab Streaming Layer family: any LSL motion-capture stream read as devices' channels."""
