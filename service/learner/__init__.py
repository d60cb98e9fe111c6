"""The learner component: learning on request, in a worker process lowered from its start.

Not to be confused with :mod:`skillcell.learning`, the method itself (a pure library): the
learner runs ``learn_skill`` for the service. :mod:`.component` answers
``<prefix>/skills/<name>/learn``, :mod:`.worker` is the worker process.
"""
