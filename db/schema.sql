-- DYLEMA station database, schema version 1 (the base). Later versions are the
-- migrate_NNN_*.sql files next to this one, applied in order by db.store (PRAGMA user_version).
-- Units: SI; positions in local metres (east x, north y) of the field's datum; times in
-- POSIX seconds (UTC).

CREATE TABLE countries (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    iso2 TEXT
);

CREATE TABLE regions (
    id INTEGER PRIMARY KEY,
    country_id INTEGER NOT NULL REFERENCES countries(id),
    name TEXT NOT NULL,
    UNIQUE (country_id, name)
);

CREATE TABLE fields (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    country_id INTEGER REFERENCES countries(id),
    region_id INTEGER REFERENCES regions(id),
    datum_epsg INTEGER NOT NULL,            -- WGS84 UTM zone, 326zz / 327zz
    origin_easting REAL NOT NULL,           -- [m] local origin in that zone
    origin_northing REAL NOT NULL,
    boundary_json TEXT NOT NULL,            -- [[x, y], ...] local metres, CCW
    nogo_json TEXT NOT NULL DEFAULT '[]',   -- [[[x, y], ...], ...] no-go polygons
    notes TEXT NOT NULL DEFAULT '',
    created_t REAL NOT NULL
);

CREATE TABLE missions (
    id TEXT PRIMARY KEY,
    field_id INTEGER REFERENCES fields(id),
    robot_id TEXT NOT NULL,
    kind TEXT NOT NULL,                     -- coverage | path | open_loop | teleop
    state TEXT NOT NULL DEFAULT 'planned',  -- planned | running | paused | done | aborted
    started_t REAL,
    ended_t REAL,
    params_json TEXT NOT NULL DEFAULT '{}'
);

CREATE TABLE tracks (
    mission_id TEXT NOT NULL REFERENCES missions(id),
    t REAL NOT NULL,
    x REAL NOT NULL,
    y REAL NOT NULL,
    yaw REAL NOT NULL,                      -- [rad] CCW from east
    var_x REAL, var_y REAL, var_yaw REAL,   -- EKF covariance diagonal [m², rad²]
    PRIMARY KEY (mission_id, t)
);

CREATE TABLE alarms (
    id TEXT PRIMARY KEY,                    -- "<robot_id>-<seq>"
    robot_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    t REAL NOT NULL,
    mission_id TEXT,
    field_id INTEGER REFERENCES fields(id),
    x REAL NOT NULL,
    y REAL NOT NULL,
    sigma_m REAL NOT NULL,
    signal REAL NOT NULL,
    fix_quality INTEGER NOT NULL,
    hdop REAL,
    datum_epsg INTEGER,                     -- the robot's datum when it reported the alarm
    datum_easting REAL,
    datum_northing REAL,
    status TEXT NOT NULL DEFAULT 'unconfirmed',  -- latest of alarm_status (denormalized)
    received_t REAL NOT NULL,
    UNIQUE (robot_id, seq)
);

CREATE TABLE alarm_status (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    alarm_id TEXT NOT NULL REFERENCES alarms(id),
    t REAL NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('unconfirmed', 'confirmed', 'false_alarm', 'cleared')),
    note TEXT NOT NULL DEFAULT '',
    author TEXT NOT NULL DEFAULT ''
);

CREATE TABLE events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    t REAL NOT NULL,
    robot_id TEXT,
    mission_id TEXT,
    level TEXT NOT NULL CHECK (level IN ('info', 'warning', 'error')),
    code TEXT NOT NULL,
    text TEXT NOT NULL
);
