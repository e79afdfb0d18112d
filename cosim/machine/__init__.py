"""Trials on a real controller: a recipe's ``[machine]`` table (cosim.machine.section), the OPC UA
client that runs a repetition on it (cosim.machine.opcua), its place in the trial loop
(cosim.machine.plant) and ``cosim machine serve``, an FMU served as such a machine
(cosim.machine.serve).  The user's page is docs/machine-opcua.md."""
