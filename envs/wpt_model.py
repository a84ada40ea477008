"""Energy model of the WPT-assisted IoT data-collection case study (paper Sec. V, Table IV).

The source paper's equations (Dong, Jiang, Peng, IEEE TIE 2025) are not public; this is the model proposed in
docs/envs.md, with every constant a parameter. It is pure numpy and holds no state,
so the environment and the classical solvers price routes with the same code.

Per device i with data D_i (MB), the UAV hovers above it to charge it by wireless power transfer, then collects:

- collection time      t_col = D_i * 1024 / R                     (R in KB/s, 1 MB = 1024 KB)
- energy to upload     E_req = P_T * t_col                        (device transmit power P_T)
- charging time        t_ch  = E_req / P_harv                     (harvested power P_harv at the device)
- hover energy         E_hov = P_H (t_ch + t_col) + P_WPT t_ch + P_C t_col

where P_H is the hover power, P_WPT the UAV's WPT transmit power (counted on the UAV while it charges), and P_C the
UAV's data-collection (receive) power. Flight is at constant speed v and power P_F: E_fly = P_F * d / v for a
horizontal distance d, and each route also climbs to and descends from the flight height H at the depot
(2 H of vertical flight at the same power and speed). The battery holds E_bat = mAh / 1000 * V * 3600 joules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KB_PER_MB = 1024.0
SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class WptEnergyModel:
    """Physical constants of one UAV type and the IoT devices' link.

    :param speed_mps: cruise speed v.
    :param height_m: flight height H (climbed after take-off and descended before landing at the depot).
    :param flight_power_w: flight power P_F.
    :param hover_power_w: hover power P_H.
    :param battery_mah: battery capacity.
    :param battery_v: battery voltage (an assumption: 11.1 V, a 3S LiPo).
    :param upload_rate_kbps: device-to-UAV data rate R in KB/s.
    :param collection_power_w: UAV data-collection power P_C.
    :param device_tx_power_w: device transmit power P_T.
    :param harvested_power_w: power harvested by the device while charged, P_harv.
    :param wpt_power_w: UAV's WPT transmit power P_WPT.
    """

    speed_mps: float = 10.0
    height_m: float = 20.0
    flight_power_w: float = 75.0
    hover_power_w: float = 50.0
    battery_mah: float = 2550.0
    battery_v: float = 11.1
    upload_rate_kbps: float = 1024.0
    collection_power_w: float = 0.5
    device_tx_power_w: float = 0.5
    harvested_power_w: float = 50.0
    wpt_power_w: float = 50.0

    @property
    def battery_j(self) -> float:
        """Usable battery energy E_bat in joules."""
        return self.battery_mah / 1000.0 * self.battery_v * SECONDS_PER_HOUR

    @property
    def climb_j(self) -> float:
        """Energy of one vertical leg between the ground and the flight height."""
        return float(self.flight_j(self.height_m))

    def flight_j(self, distance_m: np.ndarray | float) -> np.ndarray:
        """E_fly = P_F * d / v."""
        return self.flight_power_w * np.asarray(distance_m, dtype=np.float64) / self.speed_mps

    def collection_time_s(self, data_mb: np.ndarray | float) -> np.ndarray:
        """t_col = D * 1024 / R."""
        return np.asarray(data_mb, dtype=np.float64) * KB_PER_MB / self.upload_rate_kbps

    def charging_time_s(self, data_mb: np.ndarray | float) -> np.ndarray:
        """t_ch = P_T t_col / P_harv: the time to deliver the energy the device spends uploading."""
        return self.device_tx_power_w * self.collection_time_s(data_mb) / self.harvested_power_w

    def hover_j(self, data_mb: np.ndarray | float) -> np.ndarray:
        """E_hov = P_H (t_ch + t_col) + P_WPT t_ch + P_C t_col."""
        t_col = self.collection_time_s(data_mb)
        t_ch = self.charging_time_s(data_mb)
        return self.hover_power_w * (t_ch + t_col) + self.wpt_power_w * t_ch + self.collection_power_w * t_col
