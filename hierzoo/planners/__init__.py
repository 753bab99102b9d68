"""The shipped planners: scripted operators, the expert, optim, the learned policy and its guided search, the teacher hier.pt imitates (the protocol they follow is :mod:`hierzoo.planner`)."""
