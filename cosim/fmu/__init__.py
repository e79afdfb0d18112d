"""Everything cosim knows about FMUs, one concept per module.

Data flows one way: a recipe names a plant, :mod:`cosim.plant` (the public names) opens it from
here, and the run machinery (:mod:`cosim.loop`, :mod:`cosim.sweep`, the learners) steps it.  No
module in this package imports the run machinery back (``tests/test_structure.py`` checks it).

Opening a plant

- :mod:`cosim.fmu.opening`: :func:`~cosim.fmu.opening.open_plant`, a bundled plant by name or any
  ``.fmu`` by path, in this process or isolated;
- :mod:`cosim.fmu.plant`: :class:`~cosim.fmu.plant.FmuPlant`, the in-process plant, assembled from
  the parts below, and :func:`~cosim.fmu.plant.check_plant`;
- :mod:`cosim.fmu.trial`: :class:`~cosim.fmu.trial.Trial`, what a trial returns;
- :mod:`cosim.fmu.loading`: the description read and accepted, the step checked, the archive
  extracted, the adapter instantiated;
- :mod:`cosim.fmu.variables`: the variable table, FMI 3 array shapes and element names
  (:class:`~cosim.fmu.variables.VariableLayout`) and the buffers of one FMI call
  (:class:`~cosim.fmu.variables.Transfers`);
- :mod:`cosim.fmu.parameters`: parameter values checked against their FMI type and range, and set
  at the start of every trial;
- :mod:`cosim.fmu.stepping`: a trial, sample by sample in Python or in one native call.

Speaking FMI

- :mod:`cosim.fmu.fmi2`, :mod:`cosim.fmu.fmi3`: the adapters over fmpy, co-simulation and model
  exchange (the only modules that call fmpy's FMI functions);
- :mod:`cosim.fmu.model_exchange`: a model-exchange FMU driven like a co-simulation one (held
  inputs, CVode, events);
- :mod:`cosim.fmu.native`: the compiled whole-trial loop (C sources in ``cosim/fmu/_native/``);
- :mod:`cosim.fmu.log`: the FMU's log messages, bounded, and the ring an isolated child writes.

Isolation

- :mod:`cosim.fmu.isolation`: :class:`~cosim.fmu.isolation.IsolatedPlant`, an FMU in a child
  process with time limits;
- :mod:`cosim.fmu.child`: that child process's side;
- :mod:`cosim.fmu.wire`: the framed protocol between them (no pickles: nothing the child sends can
  run code);
- :mod:`cosim.fmu.sandbox`: the child's sandbox (namespaces, Landlock, seccomp, rlimits, a minimal
  environment).

Archives and builds

- :mod:`cosim.fmu.archive`: checks of an ``.fmu`` before anything in it runs (paths, sizes,
  description, binary);
- :mod:`cosim.fmu.inspect`: ``cosim inspect``, what an FMU offers, as cosim would run it;
- :mod:`cosim.fmu.build`: the bundled plants, built from ``fmus/`` into cached FMUs.
"""
