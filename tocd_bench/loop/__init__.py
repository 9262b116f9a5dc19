"""One episode in the closed loop: the slot loop, the transport of one frame, the score."""
