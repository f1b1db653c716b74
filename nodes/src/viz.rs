//! The Trash-Grid world as standard ROS 2 visualization messages, which RViz2 and Foxglove show
//! without plugins: `nav_msgs/OccupancyGrid` (the grid and the station), `visualization_msgs/
//! MarkerArray` (robots with heading and load, small and big trash, each robot's subgoal as text)
//! and `geometry_msgs/PoseArray` (the robots). The sim publishes them on `/sim/map`,
//! `/sim/markers` and `/sim/robot_poses`, stamped with the wall clock, in frame [`FRAME_ID`].
//!
//! Geometry: 1 m per cell; cell (row, col) has its centre at x = col + 0.5, y = rows - row - 0.5
//! (row 0 at the top of the picture, ROS's x east / y north, z up); heading 0 east, 1 south,
//! 2 west, 3 north as yaw 0, -pi/2, pi, pi/2.
//!
//! The serde structs follow the `.msg` files in `nodes/ros_msgs/` field by field (CDR layout).

use serde::{Deserialize, Serialize};

use gmah_msgs::GridState;

/// The fixed frame of every visualization message.
pub const FRAME_ID: &str = "map";

/// `builtin_interfaces/Time` (and `Duration`, which has the same layout).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn now() -> Time {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Time {
            sec: i32::try_from(d.as_secs()).unwrap_or(i32::MAX),
            nanosec: d.subsec_nanos(),
        }
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/Point` (and `Vector3`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion::yaw(0.0)
    }
}

impl Quaternion {
    /// A rotation by `yaw` radians about z.
    pub fn yaw(yaw: f64) -> Quaternion {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: (yaw / 2.0).sin(),
            w: (yaw / 2.0).cos(),
        }
    }
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `std_msgs/ColorRGBA`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRGBA {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

/// `nav_msgs/MapMetaData`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MapMetaData {
    pub map_load_time: Time,
    pub resolution: f32,
    pub width: u32,
    pub height: u32,
    pub origin: Pose,
}

/// `nav_msgs/OccupancyGrid`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGrid {
    pub header: Header,
    pub info: MapMetaData,
    pub data: Vec<i8>,
}

/// `geometry_msgs/PoseArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseArray {
    pub header: Header,
    pub poses: Vec<Pose>,
}

/// `sensor_msgs/CompressedImage` (an empty texture in our markers).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

/// `visualization_msgs/UVCoordinate`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UVCoordinate {
    pub u: f32,
    pub v: f32,
}

/// `visualization_msgs/MeshFile`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    pub filename: String,
    pub data: Vec<u8>,
}

/// `visualization_msgs/Marker` (Kilted's layout, with texture and mesh fields).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    #[serde(rename = "type")]
    pub kind: i32,
    pub action: i32,
    pub pose: Pose,
    pub scale: Point,
    pub color: ColorRGBA,
    pub lifetime: Time,
    pub frame_locked: bool,
    pub points: Vec<Point>,
    pub colors: Vec<ColorRGBA>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UVCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    pub const ARROW: i32 = 0;
    pub const CUBE: i32 = 1;
    pub const SPHERE: i32 = 2;
    pub const TEXT_VIEW_FACING: i32 = 9;
    pub const ADD: i32 = 0;
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/MarkerArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

/// The ROS type names of the three visualization messages.
pub const OCCUPANCY_GRID: &str = "nav_msgs/msg/OccupancyGrid";
pub const MARKER_ARRAY: &str = "visualization_msgs/msg/MarkerArray";
pub const POSE_ARRAY: &str = "geometry_msgs/msg/PoseArray";

/// Cell codes of `GridState.cells` (SPEC 2.1 global state) that are drawn as markers (robots
/// come from the agent fields, the station from the map).
const SMALL: u8 = 2;
const BIG: u8 = 3;

/// Occupancy values: free, the station (drawn light grey), trash and robots are markers.
const FREE: i8 = 0;
const STATION_OCCUPANCY: i8 = 30;

/// Subgoal names (SPEC 2.1) for the marker text.
const SUBGOALS: [&str; 4] = ["FindTrash", "PickupSTrash", "PickupBTrash", "PutTrash"];

fn robot_color(agent: usize) -> ColorRGBA {
    const C: [(f32, f32, f32); 4] = [
        (0.12, 0.47, 0.71),
        (1.0, 0.5, 0.05),
        (0.17, 0.63, 0.17),
        (0.58, 0.4, 0.74),
    ];
    let (r, g, b) = C[agent % C.len()];
    ColorRGBA { r, g, b, a: 1.0 }
}

/// Renders one `GridState` of a `rows` x `cols` grid whose station cells are `station`
/// (row-major cell indices; robots standing there hide them in `cells`).
pub struct WorldView {
    rows: usize,
    cols: usize,
    station: Vec<usize>,
}

impl WorldView {
    pub fn new(rows: usize, cols: usize, station: Vec<usize>) -> WorldView {
        WorldView {
            rows,
            cols,
            station,
        }
    }

    fn centre(&self, row: usize, col: usize, z: f64) -> Point {
        Point {
            x: col as f64 + 0.5,
            y: (self.rows - row) as f64 - 0.5,
            z,
        }
    }

    fn header(stamp: Time) -> Header {
        Header {
            stamp,
            frame_id: FRAME_ID.to_string(),
        }
    }

    /// The map: the grid's cells, the station marked.
    pub fn map(&self, stamp: Time) -> OccupancyGrid {
        let mut data = vec![FREE; self.rows * self.cols];
        for &cell in &self.station {
            let (row, col) = (cell / self.cols, cell % self.cols);
            if row < self.rows {
                // OccupancyGrid rows start at the origin (the bottom of our picture).
                data[(self.rows - 1 - row) * self.cols + col] = STATION_OCCUPANCY;
            }
        }
        OccupancyGrid {
            header: Self::header(stamp),
            info: MapMetaData {
                map_load_time: stamp,
                resolution: 1.0,
                width: self.cols as u32,
                height: self.rows as u32,
                origin: Pose::default(),
            },
            data,
        }
    }

    /// The robots' poses (agent-id order), facing their heading.
    pub fn poses(&self, state: &GridState, stamp: Time) -> PoseArray {
        let poses = (0..state.agent_rows.len())
            .map(|i| self.robot_pose(state, i))
            .collect();
        PoseArray {
            header: Self::header(stamp),
            poses,
        }
    }

    fn robot_pose(&self, state: &GridState, i: usize) -> Pose {
        let row = usize::from(state.agent_rows[i]);
        let col = usize::from(*state.agent_cols.get(i).unwrap_or(&0));
        let dir = *state.agent_dirs.get(i).unwrap_or(&0);
        let yaw = match dir {
            0 => 0.0,
            1 => -std::f64::consts::FRAC_PI_2,
            2 => std::f64::consts::PI,
            _ => std::f64::consts::FRAC_PI_2,
        };
        Pose {
            position: self.centre(row, col, 0.2),
            orientation: Quaternion::yaw(yaw),
        }
    }

    /// Robots (arrows, with load and subgoal as text), small trash (spheres) and big trash
    /// (cubes). The first marker clears the previous frame's (delivered trash disappears).
    /// `subgoals[i]` is robot i's current subgoal, if it has one.
    pub fn markers(&self, state: &GridState, subgoals: &[Option<u8>], stamp: Time) -> MarkerArray {
        let header = Self::header(stamp);
        let mut markers = vec![Marker {
            header: header.clone(),
            action: Marker::DELETEALL,
            ..Default::default()
        }];
        let mut add = |ns: &str, id: usize, kind: i32, pose: Pose, scale: Point, color, text| {
            markers.push(Marker {
                header: header.clone(),
                ns: ns.to_string(),
                id: id as i32,
                kind,
                action: Marker::ADD,
                pose,
                scale,
                color,
                text,
                ..Default::default()
            });
        };
        for i in 0..state.agent_rows.len() {
            let pose = self.robot_pose(state, i);
            add(
                "robots",
                i,
                Marker::ARROW,
                pose,
                Point {
                    x: 0.8,
                    y: 0.3,
                    z: 0.3,
                },
                robot_color(i),
                String::new(),
            );
            let load = state.agent_loads.get(i).copied().unwrap_or(0);
            let subgoal = match subgoals.get(i).copied().flatten() {
                Some(g) => SUBGOALS.get(usize::from(g)).copied().unwrap_or("?"),
                None => "no subgoal",
            };
            let mut above = pose;
            above.position.z = 1.0;
            add(
                "robot_labels",
                i,
                Marker::TEXT_VIEW_FACING,
                above,
                Point {
                    x: 0.0,
                    y: 0.0,
                    z: 0.35,
                },
                ColorRGBA {
                    r: 1.0,
                    g: 1.0,
                    b: 1.0,
                    a: 1.0,
                },
                format!("robot_{i} load {load}: {subgoal}"),
            );
        }
        for (cell, &code) in state.cells.0.iter().enumerate() {
            let (row, col) = (cell / self.cols, cell % self.cols);
            let (ns, kind, size, color) = match code {
                SMALL => (
                    "small_trash",
                    Marker::SPHERE,
                    0.4,
                    ColorRGBA {
                        r: 0.2,
                        g: 0.8,
                        b: 0.2,
                        a: 1.0,
                    },
                ),
                BIG => (
                    "big_trash",
                    Marker::CUBE,
                    0.7,
                    ColorRGBA {
                        r: 0.55,
                        g: 0.35,
                        b: 0.15,
                        a: 1.0,
                    },
                ),
                _ => continue,
            };
            add(
                ns,
                cell,
                kind,
                Pose {
                    position: self.centre(row, col, size / 2.0),
                    orientation: Quaternion::default(),
                },
                Point {
                    x: size,
                    y: size,
                    z: size,
                },
                color,
                String::new(),
            );
        }
        MarkerArray { markers }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmah_msgs::Cells;

    const AGENT: u8 = 1;
    const STATION: u8 = 4;

    fn state() -> GridState {
        let mut cells = [0u8; 100];
        cells[0] = AGENT;
        cells[35] = SMALL;
        cells[47] = BIG;
        cells[86] = STATION;
        GridState {
            episode: 0,
            step: 3,
            cells: Cells(cells),
            agent_rows: vec![0],
            agent_cols: vec![0],
            agent_dirs: vec![1],
            agent_loads: vec![2],
            trash_left: 2,
        }
    }

    #[test]
    fn map_marks_the_station_bottom_up() {
        let view = WorldView::new(10, 10, vec![86, 99]);
        let map = view.map(Time::default());
        assert_eq!(
            (map.info.width, map.info.height, map.data.len()),
            (10, 10, 100)
        );
        // Row 8 col 6 is map row 1 (from the bottom), col 6.
        assert_eq!(map.data[10 + 6], STATION_OCCUPANCY);
        assert_eq!(map.data[9], STATION_OCCUPANCY);
        assert_eq!(map.data.iter().filter(|&&v| v != FREE).count(), 2);
        assert_eq!(map.header.frame_id, "map");
    }

    #[test]
    fn markers_and_poses_follow_the_state() {
        let view = WorldView::new(10, 10, vec![86]);
        let s = state();
        let poses = view.poses(&s, Time::default());
        assert_eq!(poses.poses.len(), 1);
        let p = poses.poses[0];
        assert_eq!((p.position.x, p.position.y), (0.5, 9.5));
        // Facing south: yaw -pi/2.
        assert!((p.orientation.z + (std::f64::consts::FRAC_PI_4).sin()).abs() < 1e-12);
        let m = view.markers(&s, &[Some(1)], Time::default());
        assert_eq!(m.markers[0].action, Marker::DELETEALL);
        let kinds: Vec<(&str, i32)> = m.markers[1..]
            .iter()
            .map(|m| (m.ns.as_str(), m.kind))
            .collect();
        assert_eq!(
            kinds,
            [
                ("robots", Marker::ARROW),
                ("robot_labels", Marker::TEXT_VIEW_FACING),
                ("small_trash", Marker::SPHERE),
                ("big_trash", Marker::CUBE)
            ]
        );
        assert_eq!(m.markers[2].text, "robot_0 load 2: PickupSTrash");
        // Cell 35 = row 3, col 5.
        assert_eq!(m.markers[3].pose.position.x, 5.5);
        assert_eq!(m.markers[3].pose.position.y, 6.5);
    }
}
