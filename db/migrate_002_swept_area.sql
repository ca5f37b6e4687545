-- Schema version 2: the ground each mission swept with the detector (exported to deminers
-- with the alarms), and the indexes the exports and replays use.

CREATE TABLE swept_areas (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    mission_id TEXT NOT NULL REFERENCES missions(id),
    t REAL NOT NULL,
    polygon_json TEXT NOT NULL              -- [[x, y], ...] local metres
);

CREATE INDEX alarms_by_field ON alarms (field_id);
CREATE INDEX alarms_by_mission ON alarms (mission_id);
CREATE INDEX alarm_status_by_alarm ON alarm_status (alarm_id, id);
