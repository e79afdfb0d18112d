"""two_mass_mechanics written in Python and exported by PythonFMU (FMI 2.0 co-simulation): the stand-in
for a vendor's mechanics FMU in the split two_mass system.  The same variables as the C component
(fmus/two_mass_mechanics/variables.toml); its own code, written from eqs. (34) of Wallen, Norrlof &
Gunnarsson (2009) in second-order form, M q'' + C q' + K q = (k_u u, 0) with q = (y, z), and integrated
by scipy: one exact zero-order-hold step per Ts with the torque held, as the C component does.

Build:  pythonfmu build -f two_mass_mechanics_py.py   (gives TwoMassMechanicsPy.fmu; needs numpy and
scipy where it runs)."""

from xml.etree.ElementTree import SubElement

import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from scipy.linalg import expm

PARAMETERS = {   # name: (start, description), as in the C component's variable table
    "J_m": (0.05, "motor inertia, referred to the arm side (kg m2)"),
    "J_a": (0.1, "arm inertia (kg m2)"),
    "k": (500.0, "spring stiffness of the gearbox (N m/rad)"),
    "d": (0.5, "spring damping of the gearbox (N m s/rad)"),
    "f_m": (0.1, "viscous friction on the motor side (N m s/rad)"),
    "k_u": (1.0, "torque per unit of controller output (N m per unit u_bar)"),
    "r_g": (1.0, "gear ratio: motor angle y relates to arm angle z as r_g y ~ z"),
    "Ts": (0.001, "integration step (s): one exact zero-order-hold step per Ts"),
}
OUTPUTS = {
    "motor_angle": "y: motor angle (arm side), measured by the motor encoder (rad)",
    "arm_angle": "z: arm angle, the controlled variable (rad)",
    "arm_acceleration": "arm angular acceleration (rad/s2)",
}


class TwoMassMechanicsPy(Fmi2Slave):
    """The flexible two-mass joint, torque in, motor and arm angles out."""

    author = "cosim"
    description = "Flexible two-mass robot joint alone (Wallen et al. 2009, eqs. 34), in Python (PythonFMU)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.001)
        self.values = {name: start for name, (start, _) in PARAMETERS.items()}
        self.values.update(torque=0.0, motor_angle=0.0, arm_angle=0.0, arm_acceleration=0.0)
        for name, (_, text) in PARAMETERS.items():
            self._register(name, Fmi2Causality.parameter, text, Fmi2Variability.fixed)
        self._register("torque", Fmi2Causality.input, "u_bar: controller output, held over the communication step")
        for name, text in OUTPUTS.items():
            self._register(name, Fmi2Causality.output, text)
        self._state = np.zeros(4)   # (y, z, dy/dt, dz/dt)

    def _register(self, name, causality, description, variability=Fmi2Variability.continuous):
        setter = None if causality == Fmi2Causality.output else (lambda v, n=name: self.values.__setitem__(n, v))
        self.register_variable(Real(name, causality=causality, variability=variability, description=description,
                                    getter=lambda n=name: self.values[n], setter=setter))

    def to_xml(self, model_options=dict()):
        """PythonFMU's description, plus what it leaves out: the outputs follow from the state alone
        (no direct feedthrough from the torque, so an importer may step this FMU after its controller),
        and they are the initial unknowns that FMI 2.0 requires to be listed."""
        root = super().to_xml(model_options)
        structure = root.find("ModelStructure")
        initial = SubElement(structure, "InitialUnknowns")
        for unknown in structure.find("Outputs"):
            unknown.set("dependencies", "")
            SubElement(initial, "Unknown", {"index": unknown.get("index")})
        return root

    def exit_initialization_mode(self):
        v = self.values
        M = np.diag([v["J_m"], v["J_a"]])
        C = np.array([[v["f_m"] + v["r_g"] ** 2 * v["d"], -v["r_g"] * v["d"]], [-v["r_g"] * v["d"], v["d"]]])
        K = np.array([[v["r_g"] ** 2 * v["k"], -v["r_g"] * v["k"]], [-v["r_g"] * v["k"], v["k"]]])
        A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
        B = np.concatenate([np.zeros(2), np.linalg.solve(M, [v["k_u"], 0.0])])
        augmented = np.zeros((5, 5))
        augmented[:4, :4], augmented[:4, 4] = A, B
        E = expm(augmented * v["Ts"])
        self._Ad, self._Bd, self._A = E[:4, :4], E[:4, 4], A
        self._state = np.zeros(4)
        self._outputs()

    def _outputs(self):
        x = self._state
        self.values.update(motor_angle=float(x[0]), arm_angle=float(x[1]), arm_acceleration=float(self._A[3] @ x))

    def do_step(self, current_time, step_size):
        samples = round(step_size / self.values["Ts"])
        if samples < 1 or abs(step_size / self.values["Ts"] - samples) > 1e-9 * samples:
            self.log(f"communication step {step_size} s is not a whole multiple of Ts = {self.values['Ts']} s")
            return False
        for _ in range(samples):
            self._state = self._Ad @ self._state + self._Bd * self.values["torque"]
        self._outputs()
        return True
