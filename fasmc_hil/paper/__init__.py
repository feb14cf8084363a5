"""The paper's experiments, claims and report (`fasmc-hil paper`): experiments -> runner -> claims -> report."""
