"""The paper's missions as plain text: its example mission (Sec. III-A) and its two case studies, written from the
simulation-setting text of Sec. IV-A (Case 1, MEC) and Sec. V-A (Case 2, WPT-assisted IoT data collection)."""

PAPER_EXAMPLE = (
    "Please dispatch 10 UAVs to collect data from 100 IoT devices in a designated area, optimizing for energy "
    "consumption"
)
CASE_1_MEC = (
    "Plan the trajectories of UAVs in a UAV-assisted mobile edge computing (MEC) system. The simulation area covers "
    "400 × 400 meters, with 200 User Equipments (UEs) and four UAVs. Each UE generates one task in each time slot, "
    "where the communication data size of each task is selected between 10 and 50 KB, and the computational resource "
    "demand is chosen within the range of 2 × 10^9 to 2 × 10^10 CPU cycles. The episode lasts 60 time slots. "
    "Minimise the total energy consumption of all UEs."
)
CASE_2_DATA_COLLECTION = (
    "Plan the trajectories of UAVs in a Wireless Power Transfer (WPT)-assisted Internet of Things (IoT) system. The "
    "study area encompasses a region measuring 1000 × 1000 meters, in which 500 IoT Devices (IoTDs) are randomly "
    "deployed. The amount of data collected by each IoTD is randomly drawn from the interval between 0.2 and 1.5 MB. "
    "There are 4 UAVs with a data storage capacity of 150 MB and a battery capacity of 2550 mAh, flying at 10 m/s at "
    "a flight height of 20 m. Minimise the total UAV energy consumption."
)
