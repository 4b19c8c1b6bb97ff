"""Where frames come from: recordings, the simulated plant and its sensor models, STIM300."""
