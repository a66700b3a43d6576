"""simglucose (the UVa/Padova type-1 diabetes simulator) as a seeded gymnasium environment.

Upstream's gymnasium class needs three fixes, made here without changing the simulation:
1. numpy >= 2.4: the basal rate must reach the ODE as a Python float, or it raises.
2. `reset(seed)` is ignored upstream and every reset replays the same day. Here every reset
   draws the patient's initial state, the sensor noise, the meal scenario and the start hour from
   the environment's own gymnasium RNG, so seeded resets start new, reproducible days.
3. Speed: about 90% of a step upstream is pandas' `Series.__getattr__` on the patient parameters.
   They are copied into a plain namespace (keeping `.iloc`, which reset uses); trajectories are
   bit-identical, steps about ten times faster.
The observation is a window of the last `history` CGM readings (mg/dL, newest first), so that the
state is closer to Markov; the action is the basal insulin rate in U/min. An episode ends when
blood glucose leaves (10, 600) mg/dL (terminated) or after `max_episode_steps` 3-minute steps
(truncated; 480 = 24 h).

Reward (`reward` in the config):
- "risk": minus the risk index (Kovatchev et al.'s LBGI + HBGI) of the step's newest CGM reading,
  a level reward: each step pays for its own glycaemic risk: 0 at 112 mg/dL, about -7.8 at both
  ends of the 70-180 range, -18 at 54, -34 at 300, -100 at 600 mg/dL.
- "risk_diff": upstream's default, the risk of the previous reading minus the current one. It
  telescopes: an episode's return is its first reading's risk minus its last one's, whatever
  happened in between, so it says little about the day itself.
"""

from collections import deque
from datetime import datetime
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pandas as pd
from simglucose.actuator.pump import INSULIN_PUMP_PARA_FILE, InsulinPump
from simglucose.controller.base import Action
from simglucose.patient.t1dpatient import PATIENT_PARA_FILE, T1DPatient
from simglucose.sensor.cgm import SENSOR_PARA_FILE, CGMSensor
from simglucose.analysis.risk import risk_index
from simglucose.simulation.env import T1DSimEnv, risk_diff
from simglucose.simulation.scenario_gen import RandomScenario

_TABLES = {}


def negative_risk(cgm_last_hour):
    """Minus the risk index of the newest CGM reading (a level reward; see the module text)."""
    return -float(risk_index([cgm_last_hour[-1]], 1)[2])


REWARDS = {"risk": negative_risk, "risk_diff": risk_diff}


def _row(path, name):
    """One named row of a simglucose parameter table (each table is read once per process)."""
    if path not in _TABLES:
        _TABLES[path] = pd.read_csv(path)
    table = _TABLES[path]
    rows = table.loc[table.Name == name]
    if len(rows) != 1:
        known = ", ".join(table.Name)
        raise ValueError(f"unknown simglucose name {name!r} (known: {known})")
    return rows.squeeze()


class FastParams(SimpleNamespace):
    """A patient's parameters as plain attributes; `.iloc` still reads the original Series."""

    def __init__(self, series):
        super().__init__(**{key: series[key] for key in series.index})
        self.iloc = series.iloc


class Simglucose(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, patient, history=4, sensor="Dexcom", pump="Insulet", reward="risk_diff"):
        if reward not in REWARDS:
            raise ValueError(f"unknown simglucose reward {reward!r} (known: {', '.join(REWARDS)})")
        self._reward = REWARDS[reward]
        self.patient_name = patient
        self.history = int(history)
        self._patient_params = FastParams(_row(PATIENT_PARA_FILE, patient))
        self._sensor_params = _row(SENSOR_PARA_FILE, sensor)
        self._pump_params = _row(INSULIN_PUMP_PARA_FILE, pump)
        # The patient's steady-state basal rate (U/min): behaviour policies act around it.
        self.basal_rate = float(self._patient_params.u2ss * self._patient_params.BW / 6000)
        max_basal = float(self._pump_params["max_basal"])
        self.observation_space = gym.spaces.Box(0.0, 1000.0, shape=(self.history,), dtype=np.float32)
        self.action_space = gym.spaces.Box(0.0, max_basal, shape=(1,), dtype=np.float32)
        self._sim = None
        self._cgm = deque(maxlen=self.history)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        patient_seed, sensor_seed, scenario_seed = (int(s) for s in self.np_random.integers(0, 2**31, size=3))
        start = datetime(2018, 1, 1, int(self.np_random.integers(0, 24)), 0, 0)
        patient = T1DPatient(self._patient_params, random_init_bg=True, seed=patient_seed)
        sensor = CGMSensor(self._sensor_params, seed=sensor_seed)
        scenario = RandomScenario(start_time=start, seed=scenario_seed)
        self._sim = T1DSimEnv(patient, sensor, InsulinPump(self._pump_params), scenario)
        cgm = float(self._sim.reset().observation.CGM)
        self._cgm.clear()
        self._cgm.extend([cgm] * self.history)
        return self._observation(), {"bg": float(self._sim.BG_hist[-1]), "cgm": cgm}

    def step(self, action):
        basal = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        result = self._sim.step(Action(basal=basal, bolus=0), reward_fun=self._reward)
        cgm = float(result.observation.CGM)
        self._cgm.appendleft(cgm)
        info = {"bg": float(result.info["bg"]), "cgm": cgm, "meal": float(result.info["meal"]),
                "risk": float(result.info["risk"])}
        return self._observation(), float(result.reward), bool(result.done), False, info

    def _observation(self):
        return np.asarray(self._cgm, dtype=np.float32)


def make(env_id, config):
    # Built directly, not through gymnasium's global registry: an id registered there keeps the
    # class of the first adapter that registered it, even when another copy of the adapter asks.
    config = dict(config)
    max_episode_steps = int(config.pop("max_episode_steps", 480))
    return gym.wrappers.TimeLimit(Simglucose(**config), max_episode_steps=max_episode_steps)
