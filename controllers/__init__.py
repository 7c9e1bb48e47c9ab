"""Controllers: what decides the control. They see a state vector, a time and a reference path —
never a simulator."""
