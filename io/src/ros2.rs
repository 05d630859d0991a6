//! ROS 2 messages in MCAP bags: which robot a topic belongs to, and a sans-I/O CDR
//! decoder for the three message types that carry robot motion.
//!
//! | schema (`ros2msg`/`ros2idl`) | message encoding | becomes |
//! |---|---|---|
//! | [`TWIST`] | `cdr` | [`Command`]: `v = linear.x`, `omega = angular.z`; time = MCAP log time |
//! | [`ODOMETRY`] | `cdr` | [`Pose2`] from `pose.pose` (yaw from the quaternion); time = header stamp |
//! | [`POSE_STAMPED`] | `cdr` | [`Pose2`] from `pose`; time = header stamp |
//!
//! A header stamp of exactly zero (publishers without a clock) falls back to the log
//! time. Time stays integer nanoseconds throughout. The robot of a channel comes from its
//! topic through [`TopicPatterns`] (default `/{robot}/**`: the first path segment).
//!
//! The decoder reads XCDR1 (plain CDR, as every ROS 2 middleware writes by default),
//! little or big endian as the 4-byte encapsulation header says; alignment of each
//! primitive to its own size (up to 8) counts from the end of that header; a string is a
//! `u32` length that includes the terminating NUL, then the bytes. Any fault, a short
//! message, an unknown encapsulation, a string that runs past the end, is a
//! [`RejectReason::Cdr`], never a panic. Bytes after the message are ignored (padding).
//!
//! [`encode`] is the matching encoder, and [`Ros2BagWriter`] writes `ros2`-profile MCAP
//! bags with it: jointplan's tests and fixtures use them, they are not needed to read.
//!
//! ```
//! use jointplan_io::ros2::{encode, observation, MessageType, TopicPatterns};
//! use jointplan_schemas::Command;
//!
//! let patterns = TopicPatterns::default();
//! assert_eq!(patterns.robot("/r1/cmd_vel"), Some("r1"));
//! let bytes = encode::twist(true, [0.5, 0.0, 0.0], [0.0, 0.0, 0.1]);
//! let obs = observation("r1", MessageType::Twist, 42, &bytes).unwrap();
//! assert_eq!((obs.t_ns, obs.command), (42, Some(Command { v: 0.5, omega: 0.1 })));
//! ```

use std::fmt;
use std::str::FromStr;

use jointplan_schemas::{Command, Observation, Pose2, RejectReason};

/// Schema name of `geometry_msgs/msg/Twist`.
pub const TWIST: &str = "geometry_msgs/msg/Twist";
/// Schema name of `nav_msgs/msg/Odometry`.
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
/// Schema name of `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED: &str = "geometry_msgs/msg/PoseStamped";
/// The message encoding ROS 2 bags use for these types.
pub const CDR_ENCODING: &str = "cdr";
/// The MCAP profile of ROS 2 bags.
pub const ROS2_PROFILE: &str = "ros2";

/// A ROS 2 message type jointplan reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MessageType {
    /// [`TWIST`]: a command.
    Twist,
    /// [`ODOMETRY`]: a pose.
    Odometry,
    /// [`POSE_STAMPED`]: a pose.
    PoseStamped,
}

impl MessageType {
    /// Every type read, in declaration order.
    pub const ALL: [MessageType; 3] = [
        MessageType::Twist,
        MessageType::Odometry,
        MessageType::PoseStamped,
    ];

    /// The type of a schema name, if jointplan reads it.
    pub fn from_schema_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.schema_name() == name)
    }

    /// The schema name, e.g. `geometry_msgs/msg/Twist`.
    pub const fn schema_name(self) -> &'static str {
        match self {
            MessageType::Twist => TWIST,
            MessageType::Odometry => ODOMETRY,
            MessageType::PoseStamped => POSE_STAMPED,
        }
    }

    /// The top-level `.msg` definition, as written into the schema of bags made here.
    pub const fn definition(self) -> &'static str {
        match self {
            MessageType::Twist => "Vector3 linear\nVector3 angular\n",
            MessageType::Odometry => {
                "std_msgs/Header header\nstring child_frame_id\n\
                 geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"
            }
            MessageType::PoseStamped => "std_msgs/Header header\nPose pose\n",
        }
    }
}

impl fmt::Display for MessageType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.schema_name())
    }
}

// ---------------------------------------------------------------------------------------
// Topic patterns

#[derive(Clone, Debug, PartialEq, Eq)]
enum Token {
    Literal(String),
    /// `{robot}`: one or more characters other than `/`.
    Robot,
    /// `*`: zero or more characters other than `/`.
    Star,
    /// `**`: zero or more characters of any kind.
    DoubleStar,
}

/// Which part of a topic names the robot: a topic with one `{robot}` placeholder.
///
/// `{robot}` matches one or more characters other than `/`, `*` any run of characters
/// other than `/` (one path segment or part of one), `**` anything, `/` included (so
/// `/**/x` needs a segment before `x`: it matches `/a/x`, not `/x`); every other
/// character matches itself, and the whole topic must match. Examples:
/// `/{robot}/**` (the default: the first path segment), `/{robot}/cmd_vel`,
/// `/fleet/robot_{robot}/*`, `/**/{robot}/odom`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicPattern {
    text: String,
    tokens: Vec<Token>,
}

/// The default pattern: the first path segment of a topic names the robot.
pub const DEFAULT_TOPIC_PATTERN: &str = "/{robot}/**";

/// Why a topic pattern is not valid.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("invalid topic pattern `{pattern}`: {what}")]
pub struct PatternError {
    /// The pattern as given.
    pub pattern: String,
    /// What is wrong.
    pub what: &'static str,
}

impl FromStr for TopicPattern {
    type Err = PatternError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let fail = |what| PatternError {
            pattern: text.to_string(),
            what,
        };
        let mut tokens = Vec::new();
        let mut literal = String::new();
        let mut rest = text;
        let mut robots = 0;
        while let Some(c) = rest.chars().next() {
            let token = if let Some(r) = rest.strip_prefix("{robot}") {
                rest = r;
                robots += 1;
                Some(Token::Robot)
            } else if let Some(r) = rest.strip_prefix("**") {
                rest = r;
                Some(Token::DoubleStar)
            } else if let Some(r) = rest.strip_prefix('*') {
                rest = r;
                Some(Token::Star)
            } else if c == '{' || c == '}' {
                return Err(fail("the only placeholder is `{robot}`"));
            } else {
                literal.push(c);
                rest = &rest[c.len_utf8()..];
                None
            };
            if let Some(token) = token {
                if !literal.is_empty() {
                    tokens.push(Token::Literal(std::mem::take(&mut literal)));
                }
                tokens.push(token);
            }
        }
        if !literal.is_empty() {
            tokens.push(Token::Literal(literal));
        }
        match robots {
            0 => Err(fail("it has no `{robot}`")),
            1 => Ok(Self {
                text: text.to_string(),
                tokens,
            }),
            _ => Err(fail("`{robot}` appears more than once")),
        }
    }
}

impl Default for TopicPattern {
    fn default() -> Self {
        Self {
            text: DEFAULT_TOPIC_PATTERN.to_string(),
            tokens: vec![
                Token::Literal("/".into()),
                Token::Robot,
                Token::Literal("/".into()),
                Token::DoubleStar,
            ],
        }
    }
}

impl fmt::Display for TopicPattern {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

impl TopicPattern {
    /// The robot a topic names, if the topic matches.
    pub fn robot<'t>(&self, topic: &'t str) -> Option<&'t str> {
        let (start, end) = matches(&self.tokens, topic, 0, None)?;
        topic.get(start..end)
    }
}

/// Matches `tokens` against `topic[at..]`; returns the byte range of `{robot}`.
fn matches(
    tokens: &[Token],
    topic: &str,
    at: usize,
    robot: Option<(usize, usize)>,
) -> Option<(usize, usize)> {
    let rest = topic.get(at..)?;
    let Some((first, others)) = tokens.split_first() else {
        return if rest.is_empty() { robot } else { None };
    };
    // The ends a run of characters may stop at (`min_len` chars at least, stopping at `/`
    // unless `slash`).
    let ends = move |min_len: usize, slash: bool| {
        let stop = if slash {
            rest.len()
        } else {
            rest.find('/').unwrap_or(rest.len())
        };
        rest.char_indices()
            .map(|(i, _)| i)
            .chain(std::iter::once(rest.len()))
            .filter(move |&i| i <= stop && i >= min_len)
    };
    match first {
        Token::Literal(l) => rest
            .starts_with(l.as_str())
            .then(|| matches(others, topic, at + l.len(), robot))
            .flatten(),
        Token::Robot => {
            ends(1, false).find_map(|e| matches(others, topic, at + e, Some((at, at + e))))
        }
        Token::Star => ends(0, false).find_map(|e| matches(others, topic, at + e, robot)),
        Token::DoubleStar => ends(0, true).find_map(|e| matches(others, topic, at + e, robot)),
    }
}

/// The topic patterns of a run: the first that matches a topic names its robot.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicPatterns(Vec<TopicPattern>);

impl Default for TopicPatterns {
    fn default() -> Self {
        Self(vec![TopicPattern::default()])
    }
}

impl TopicPatterns {
    /// These patterns, or the default when there are none.
    pub fn new(patterns: Vec<TopicPattern>) -> Self {
        if patterns.is_empty() {
            Self::default()
        } else {
            Self(patterns)
        }
    }

    /// Parses each pattern (see [`TopicPattern`]); none gives the default.
    pub fn parse<S: AsRef<str>>(patterns: &[S]) -> Result<Self, PatternError> {
        patterns
            .iter()
            .map(|p| p.as_ref().parse())
            .collect::<Result<Vec<_>, _>>()
            .map(Self::new)
    }

    /// The robot a topic names: by the first pattern that matches.
    pub fn robot<'t>(&self, topic: &'t str) -> Option<&'t str> {
        self.0.iter().find_map(|p| p.robot(topic))
    }

    /// The patterns.
    pub fn patterns(&self) -> &[TopicPattern] {
        &self.0
    }
}

impl fmt::Display for TopicPatterns {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "`{p}`")?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// CDR decoding

/// Why a CDR message did not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The message ends before a field it must hold.
    #[error("message too short")]
    TooShort,
    /// The encapsulation header is not plain CDR (XCDR1), big or little endian.
    #[error("encapsulation is not plain CDR (XCDR1)")]
    Encapsulation,
    /// A string's last byte is not NUL.
    #[error("string not NUL-terminated")]
    Unterminated,
}

impl From<CdrError> for RejectReason {
    fn from(e: CdrError) -> Self {
        RejectReason::Cdr {
            what: e.to_string(),
        }
    }
}

/// Reads primitives from one CDR message, after its encapsulation header.
#[derive(Clone, Debug)]
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// Reads the 4-byte encapsulation header: `00 00` big endian, `00 01` little endian.
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        let (header, body) = data.split_at_checked(4).ok_or(CdrError::TooShort)?;
        let little = match (header[0], header[1]) {
            (0, 0) => false,
            (0, 1) => true,
            _ => return Err(CdrError::Encapsulation),
        };
        Ok(Self {
            body,
            pos: 0,
            little,
        })
    }

    /// Whether the message is little endian.
    pub fn is_little_endian(&self) -> bool {
        self.little
    }

    fn take<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        let start = self.pos.next_multiple_of(N);
        let end = start.checked_add(N).ok_or(CdrError::TooShort)?;
        let bytes = self.body.get(start..end).ok_or(CdrError::TooShort)?;
        self.pos = end;
        let mut out = [0; N];
        out.copy_from_slice(bytes);
        if self.little == cfg!(target_endian = "big") {
            out.reverse();
        }
        Ok(out)
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        self.take::<8>().map(f64::from_ne_bytes)
    }

    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        self.take::<4>().map(u32::from_ne_bytes)
    }

    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        self.take::<4>().map(i32::from_ne_bytes)
    }

    /// A string's bytes, without the terminating NUL (a length of 0 reads as empty).
    pub fn string(&mut self) -> Result<&'a [u8], CdrError> {
        let len = usize::try_from(self.u32()?).map_err(|_| CdrError::TooShort)?;
        let end = self.pos.checked_add(len).ok_or(CdrError::TooShort)?;
        let bytes = self.body.get(self.pos..end).ok_or(CdrError::TooShort)?;
        self.pos = end;
        match bytes.split_last() {
            None => Ok(bytes),
            Some((&0, text)) => Ok(text),
            Some(_) => Err(CdrError::Unterminated),
        }
    }

    /// `n` `float64`s, read and dropped (covariances).
    pub fn skip_f64s(&mut self, n: usize) -> Result<(), CdrError> {
        for _ in 0..n {
            self.f64()?;
        }
        Ok(())
    }

    /// Three `float64`s (`Vector3`, `Point`).
    pub fn vector3(&mut self) -> Result<[f64; 3], CdrError> {
        Ok([self.f64()?, self.f64()?, self.f64()?])
    }

    /// A `builtin_interfaces/Time` and the frame id of a `std_msgs/Header`.
    pub fn header(&mut self) -> Result<Stamp, CdrError> {
        let sec = self.i32()?;
        let nanosec = self.u32()?;
        self.string()?;
        Ok(Stamp { sec, nanosec })
    }

    /// A `geometry_msgs/Pose`: position and orientation quaternion `(x, y, z, w)`.
    pub fn pose(&mut self) -> Result<([f64; 3], [f64; 4]), CdrError> {
        let position = self.vector3()?;
        let orientation = [self.f64()?, self.f64()?, self.f64()?, self.f64()?];
        Ok((position, orientation))
    }
}

/// A ROS 2 time stamp (`builtin_interfaces/msg/Time`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stamp {
    /// Seconds since the epoch.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Stamp {
    /// The stamp of a time in ns (seconds clamped to the `int32` range).
    pub fn from_ns(t_ns: i64) -> Self {
        let sec = t_ns.div_euclid(1_000_000_000);
        Self {
            sec: i32::try_from(sec).unwrap_or(if sec < 0 { i32::MIN } else { i32::MAX }),
            nanosec: u32::try_from(t_ns.rem_euclid(1_000_000_000)).unwrap_or(0),
        }
    }

    /// Nanoseconds since the epoch.
    pub fn to_ns(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }

    /// Whether both parts are zero (no clock).
    pub fn is_zero(self) -> bool {
        self.sec == 0 && self.nanosec == 0
    }
}

/// What one message says about its robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decoded {
    /// A velocity command (from a Twist).
    Command(Command),
    /// A pose, with the header's stamp.
    Pose {
        /// Header stamp.
        stamp: Stamp,
        /// Planar pose: x, y, and the yaw of the quaternion.
        pose: Pose2,
    },
}

/// Yaw (rotation about z) of a quaternion `(x, y, z, w)`, in (-π, π]. Unnormalised
/// quaternions give the same yaw as their normalised form; `None` for a zero quaternion.
pub fn yaw(q: [f64; 4]) -> Option<f64> {
    let [x, y, z, w] = q;
    let s = 2.0 * (w * z + x * y);
    let c = w * w + x * x - y * y - z * z;
    let zero = w == 0.0 && x == 0.0 && y == 0.0 && z == 0.0;
    (!zero).then(|| s.atan2(c))
}

/// Decodes one CDR message of type `ty`.
pub fn decode(ty: MessageType, data: &[u8]) -> Result<Decoded, RejectReason> {
    let mut r = CdrReader::new(data)?;
    let pose_of = |(position, orientation): ([f64; 3], [f64; 4])| {
        let theta = yaw(orientation).ok_or_else(|| RejectReason::Malformed {
            what: "orientation quaternion is zero".into(),
        })?;
        Ok::<_, RejectReason>(Pose2::new(position[0], position[1], theta))
    };
    match ty {
        MessageType::Twist => {
            let linear = r.vector3()?;
            let angular = r.vector3()?;
            Ok(Decoded::Command(Command {
                v: linear[0],
                omega: angular[2],
            }))
        }
        MessageType::PoseStamped => {
            let stamp = r.header()?;
            let pose = pose_of(r.pose()?)?;
            Ok(Decoded::Pose { stamp, pose })
        }
        MessageType::Odometry => {
            let stamp = r.header()?;
            r.string()?; // child_frame_id
            let pose = r.pose()?;
            r.skip_f64s(36)?;
            r.vector3()?;
            r.vector3()?;
            r.skip_f64s(36)?;
            Ok(Decoded::Pose {
                stamp,
                pose: pose_of(pose)?,
            })
        }
    }
}

/// Decodes one message of `robot` logged at `log_time_ns` into an observation, checked
/// like any other (non-finite values are rejected). The time is the header stamp of poses
/// (the log time when the stamp is zero) and the log time of commands.
pub fn observation(
    robot: &str,
    ty: MessageType,
    log_time_ns: u64,
    data: &[u8],
) -> Result<Observation, RejectReason> {
    let log_time = i64::try_from(log_time_ns).map_err(|_| RejectReason::Malformed {
        what: "log time beyond the i64 range".into(),
    })?;
    let mut obs = Observation::new(robot, log_time);
    match decode(ty, data)? {
        Decoded::Command(c) => obs.command = Some(c),
        Decoded::Pose { stamp, pose } => {
            if !stamp.is_zero() {
                obs.t_ns = stamp.to_ns();
            }
            obs.pose = Some(pose);
        }
    }
    jointplan_schemas::decode::check(&obs)?;
    Ok(obs)
}

/// Merges two observations of one robot at one time when they complement each other (say
/// a pose from odometry and a command from `cmd_vel`): `None` if they do not.
pub(crate) fn merge(a: &Observation, b: &Observation) -> Option<Observation> {
    let complementary = a.robot == b.robot
        && a.t_ns == b.t_ns
        && (a.pose.is_none() || b.pose.is_none())
        && (a.command.is_none() || b.command.is_none());
    complementary.then(|| {
        let mut m = a.clone();
        m.pose = a.pose.or(b.pose);
        m.command = a.command.or(b.command);
        m
    })
}

// ---------------------------------------------------------------------------------------
// Encoding, for tests and fixtures

/// A CDR encoder for the messages [`decode`] reads: XCDR1, either byte order.
pub mod encode {
    use super::{Stamp, TopicPattern};
    use jointplan_schemas::Pose2;

    /// Writes primitives into one CDR message, after its encapsulation header.
    #[derive(Clone, Debug)]
    pub struct CdrWriter {
        buf: Vec<u8>,
        little: bool,
    }

    impl CdrWriter {
        /// A message with the encapsulation header of the byte order asked for.
        pub fn new(little_endian: bool) -> Self {
            Self {
                buf: vec![0, u8::from(little_endian), 0, 0],
                little: little_endian,
            }
        }

        fn put<const N: usize>(&mut self, mut bytes: [u8; N]) {
            while !(self.buf.len() - 4).is_multiple_of(N) {
                self.buf.push(0);
            }
            if self.little == cfg!(target_endian = "big") {
                bytes.reverse();
            }
            self.buf.extend_from_slice(&bytes);
        }

        /// A `float64`.
        pub fn f64(&mut self, x: f64) -> &mut Self {
            self.put(x.to_ne_bytes());
            self
        }

        /// A `uint32`.
        pub fn u32(&mut self, x: u32) -> &mut Self {
            self.put(x.to_ne_bytes());
            self
        }

        /// An `int32`.
        pub fn i32(&mut self, x: i32) -> &mut Self {
            self.put(x.to_ne_bytes());
            self
        }

        /// A string: `u32` length including the NUL, the bytes, the NUL.
        pub fn string(&mut self, s: &str) -> &mut Self {
            self.u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
            self.buf.extend_from_slice(s.as_bytes());
            self.buf.push(0);
            self
        }

        /// A `std_msgs/Header`.
        pub fn header(&mut self, stamp: Stamp, frame_id: &str) -> &mut Self {
            self.i32(stamp.sec).u32(stamp.nanosec).string(frame_id)
        }

        /// A `geometry_msgs/Pose` in the plane: z = 0, rotation about z by `theta`.
        pub fn pose(&mut self, pose: &Pose2) -> &mut Self {
            let (s, c) = (pose.theta / 2.0).sin_cos();
            self.f64(pose.x).f64(pose.y).f64(0.0);
            self.f64(0.0).f64(0.0).f64(s).f64(c)
        }

        /// The message's bytes.
        pub fn finish(&self) -> Vec<u8> {
            self.buf.clone()
        }
    }

    /// A `geometry_msgs/msg/Twist`.
    pub fn twist(little_endian: bool, linear: [f64; 3], angular: [f64; 3]) -> Vec<u8> {
        let mut w = CdrWriter::new(little_endian);
        for x in linear.into_iter().chain(angular) {
            w.f64(x);
        }
        w.finish()
    }

    /// A `geometry_msgs/msg/PoseStamped`.
    pub fn pose_stamped(
        little_endian: bool,
        stamp: Stamp,
        frame_id: &str,
        pose: &Pose2,
    ) -> Vec<u8> {
        CdrWriter::new(little_endian)
            .header(stamp, frame_id)
            .pose(pose)
            .finish()
    }

    /// A `nav_msgs/msg/Odometry` with zero covariances and the given body twist
    /// `(v, omega)`.
    pub fn odometry(
        little_endian: bool,
        stamp: Stamp,
        frame_id: &str,
        child_frame_id: &str,
        pose: &Pose2,
        twist: (f64, f64),
    ) -> Vec<u8> {
        let mut w = CdrWriter::new(little_endian);
        w.header(stamp, frame_id).string(child_frame_id).pose(pose);
        for _ in 0..36 {
            w.f64(0.0);
        }
        w.f64(twist.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(twist.1);
        for _ in 0..36 {
            w.f64(0.0);
        }
        w.finish()
    }

    /// The topic of `robot` under a pattern, with `*` and `**` left empty: for tests.
    pub fn topic_for(pattern: &TopicPattern, robot: &str) -> String {
        pattern
            .to_string()
            .replace("{robot}", robot)
            .replace('*', "")
    }
}

// ---------------------------------------------------------------------------------------
// Writing bags

/// Writes `ros2`-profile MCAP bags: one channel per topic, CDR messages. For tests and
/// fixtures (jointplan reads bags; it writes its own observations as JSON).
pub struct Ros2BagWriter {
    path: std::path::PathBuf,
    writer: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    sequence: u32,
}

impl Ros2BagWriter {
    /// Creates the bag (chunked, zstd, with a summary).
    pub fn create(path: impl AsRef<std::path::Path>) -> crate::Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = std::fs::File::create(&path).map_err(|source| crate::Error::Io {
            path: path.clone(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .profile(ROS2_PROFILE)
            .library("jointplan ros2 test writer")
            .create(std::io::BufWriter::new(file))
            .map_err(|source| crate::Error::McapWrite {
                path: path.clone(),
                source,
            })?;
        Ok(Self {
            path,
            writer,
            sequence: 0,
        })
    }

    /// Adds a channel of a type jointplan reads, CDR-encoded; returns its id.
    pub fn add_topic(&mut self, topic: &str, ty: MessageType) -> crate::Result<u16> {
        self.add_channel(topic, ty.schema_name(), ty.definition(), CDR_ENCODING)
    }

    /// Adds a channel of any schema (`ros2msg` definition text) and message encoding.
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        definition: &str,
        message_encoding: &str,
    ) -> crate::Result<u16> {
        let err = |source| crate::Error::McapWrite {
            path: self.path.clone(),
            source,
        };
        let schema = self
            .writer
            .add_schema(schema_name, "ros2msg", definition.as_bytes())
            .map_err(err)?;
        self.writer
            .add_channel(schema, topic, message_encoding, &Default::default())
            .map_err(err)
    }

    /// Writes one message at `log_time_ns` (= publish time).
    pub fn write(&mut self, channel: u16, log_time_ns: u64, data: &[u8]) -> crate::Result<()> {
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|source| crate::Error::McapWrite {
                path: self.path.clone(),
                source,
            })
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> crate::Result<()> {
        self.writer
            .finish()
            .map(drop)
            .map_err(|source| crate::Error::McapWrite {
                path: self.path.clone(),
                source,
            })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    // Serialised by an independent implementation (the Python `rosbags` package, ROS 2
    // Humble type store): Twist linear (0.25, 0, 0) angular (0, 0, -0.5); PoseStamped at
    // 1700000000.123456789 in `odom`, position (1.5, -2, 0), yaw 0.75; Odometry at
    // 1700000001.000000005, `odom` / `base_link`, position (3, 4, 0), yaw 0.75,
    // pose covariance 0..35, twist as above.
    const TWIST_LE: &str = "00010000000000000000d03f0000000000000000000000000000000000000000000000000000000000000000000000000000e0bf";
    const TWIST_BE: &str = "000000003fd00000000000000000000000000000000000000000000000000000000000000000000000000000bfe0000000000000";
    const POSE_STAMPED_LE: &str = "0001000000f1536515cd5b07050000006f646f6d0000000000000000000000000000f83f00000000000000c0000000000000000000000000000000000000000000000000144276550271d73f125999ebb7c6ed3f";
    const POSE_STAMPED_BE: &str = "000000006553f100075bcd15000000056f646f6d00000000000000003ff8000000000000c0000000000000000000000000000000000000000000000000000000000000003fd77102557642143fedc6b7eb995912";
    /// The Odometry message's first 244 bytes in each order (header, child frame, pose,
    /// covariance 0..35); the rest (twist 0.25/-0.5, zero covariance) is appended below.
    const ODOMETRY_HEAD_LE: &str = "0001000001f1536505000000050000006f646f6d000000000a000000626173655f6c696e6b0000000000000000000000000008400000000000001040000000000000000000000000000000000000000000000000144276550271d73f125999ebb7c6ed3f";
    const ODOMETRY_HEAD_BE: &str = "000000006553f10100000005000000056f646f6d000000000000000a626173655f6c696e6b00000000000000400800000000000040100000000000000000000000000000000000000000000000000000000000003fd77102557642143fedc6b7eb995912";

    /// The Odometry fixture: head, covariance 0..35, twist, zero covariance.
    fn odometry_fixture(little: bool) -> Vec<u8> {
        let mut out = hex(if little {
            ODOMETRY_HEAD_LE
        } else {
            ODOMETRY_HEAD_BE
        });
        let mut put = |x: f64| {
            out.extend_from_slice(&if little {
                x.to_le_bytes()
            } else {
                x.to_be_bytes()
            })
        };
        for i in 0..36 {
            put(f64::from(i));
        }
        for x in [0.25, 0.0, 0.0, 0.0, 0.0, -0.5] {
            put(x);
        }
        for _ in 0..36 {
            put(0.0);
        }
        out
    }

    #[test]
    fn independent_fixtures_decode() {
        for little in [true, false] {
            let twist = hex(if little { TWIST_LE } else { TWIST_BE });
            assert_eq!(
                decode(MessageType::Twist, &twist),
                Ok(Decoded::Command(Command {
                    v: 0.25,
                    omega: -0.5
                }))
            );
            let ps = hex(if little {
                POSE_STAMPED_LE
            } else {
                POSE_STAMPED_BE
            });
            let Decoded::Pose { stamp, pose } = decode(MessageType::PoseStamped, &ps).unwrap()
            else {
                panic!("not a pose")
            };
            assert_eq!(stamp.to_ns(), 1_700_000_000_123_456_789);
            assert_eq!((pose.x, pose.y), (1.5, -2.0));
            assert!((pose.theta - 0.75).abs() < 1e-12, "{}", pose.theta);
            let od = odometry_fixture(little);
            assert_eq!(od.len(), 724, "the length rosbags gave");
            let obs = observation("r1", MessageType::Odometry, 9, &od).unwrap();
            assert_eq!(obs.t_ns, 1_700_000_001_000_000_005);
            let pose = obs.pose.unwrap();
            assert_eq!((pose.x, pose.y), (3.0, 4.0));
            assert!((pose.theta - 0.75).abs() < 1e-12);
            assert_eq!(obs.command, None);
        }
    }

    #[test]
    fn the_encoder_writes_what_the_independent_implementation_wrote() {
        let stamp = Stamp {
            sec: 1_700_000_000,
            nanosec: 123_456_789,
        };
        let pose = Pose2::new(1.5, -2.0, 0.75);
        assert_eq!(
            encode::twist(true, [0.25, 0.0, 0.0], [0.0, 0.0, -0.5]),
            hex(TWIST_LE)
        );
        assert_eq!(
            encode::twist(false, [0.25, 0.0, 0.0], [0.0, 0.0, -0.5]),
            hex(TWIST_BE)
        );
        // The quaternion's last bits may differ from Python's; compare the decoded pose.
        for little in [true, false] {
            let ours = encode::pose_stamped(little, stamp, "odom", &pose);
            let theirs = hex(if little {
                POSE_STAMPED_LE
            } else {
                POSE_STAMPED_BE
            });
            assert_eq!(ours.len(), theirs.len());
            assert_eq!(ours[..52], theirs[..52], "header and position");
            assert_eq!(
                decode(MessageType::PoseStamped, &ours),
                decode(MessageType::PoseStamped, &theirs)
            );
            let od = encode::odometry(
                little,
                Stamp::from_ns(1_700_000_001_000_000_005),
                "odom",
                "base_link",
                &Pose2::new(3.0, 4.0, 0.75),
                (0.25, -0.5),
            );
            assert_eq!(od.len(), 724);
            assert_eq!(od[..60], odometry_fixture(little)[..60]);
        }
    }

    #[test]
    fn faults_are_rejections() {
        let twist = hex(TWIST_LE);
        for cut in 0..twist.len() {
            let got = decode(MessageType::Twist, &twist[..cut]);
            assert_eq!(
                got.unwrap_err().to_string(),
                "CDR message too short",
                "cut at {cut}"
            );
        }
        let od = odometry_fixture(true);
        for cut in (0..od.len()).step_by(7) {
            assert!(matches!(
                observation("r", MessageType::Odometry, 0, &od[..cut]),
                Err(RejectReason::Cdr { .. })
            ));
        }
        let mut xcdr2 = twist.clone();
        xcdr2[1] = 0x07;
        assert_eq!(
            decode(MessageType::Twist, &xcdr2).unwrap_err().to_string(),
            "CDR encapsulation is not plain CDR (XCDR1)"
        );
        // A frame id whose length runs past the end, and one without its NUL.
        let mut ps = hex(POSE_STAMPED_LE);
        ps[12] = 0xff;
        assert_eq!(
            decode(MessageType::PoseStamped, &ps),
            Err(RejectReason::Cdr {
                what: "message too short".into()
            })
        );
        let mut ps = hex(POSE_STAMPED_LE);
        ps[20] = b'x';
        assert_eq!(
            decode(MessageType::PoseStamped, &ps),
            Err(RejectReason::Cdr {
                what: "string not NUL-terminated".into()
            })
        );
        // A zero quaternion has no yaw; NaN speeds are non-finite.
        let zero = encode::CdrWriter::new(true)
            .header(Stamp::default(), "")
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .f64(0.0)
            .finish();
        assert!(matches!(
            decode(MessageType::PoseStamped, &zero),
            Err(RejectReason::Malformed { .. })
        ));
        let nan = encode::twist(false, [f64::NAN, 0.0, 0.0], [0.0; 3]);
        assert!(matches!(
            observation("r", MessageType::Twist, 0, &nan),
            Err(RejectReason::NonFinite { .. })
        ));
        assert!(matches!(
            observation("r", MessageType::Twist, u64::MAX, &twist),
            Err(RejectReason::Malformed { .. })
        ));
    }

    #[test]
    fn stamps_give_the_time_and_zero_stamps_fall_back_to_the_log_time() {
        let p = Pose2::new(1.0, 2.0, -3.0);
        let stamped = encode::pose_stamped(true, Stamp::from_ns(5_000_000_007), "map", &p);
        let obs = observation("r", MessageType::PoseStamped, 99, &stamped).unwrap();
        assert_eq!(obs.t_ns, 5_000_000_007);
        assert!((obs.pose.unwrap().theta + 3.0).abs() < 1e-12);
        let unstamped = encode::pose_stamped(true, Stamp::default(), "map", &p);
        let obs = observation("r", MessageType::PoseStamped, 99, &unstamped).unwrap();
        assert_eq!(obs.t_ns, 99);
        assert_eq!(
            Stamp::from_ns(-1),
            Stamp {
                sec: -1,
                nanosec: 999_999_999
            }
        );
        assert_eq!(Stamp::from_ns(-1).to_ns(), -1);
    }

    #[test]
    fn yaw_of_unnormalised_and_turned_quaternions() {
        for theta in [-3.0, -1.0, 0.0, 0.5, 3.1] {
            let (s, c) = (theta / 2.0f64).sin_cos();
            assert!((yaw([0.0, 0.0, 3.0 * s, 3.0 * c]).unwrap() - theta).abs() < 1e-12);
        }
        // Half a turn about the axis (cos 0.15, sin 0.15, 0) takes the x axis to
        // (cos 0.3, sin 0.3, 0): yaw 0.3, upside down.
        let (s, c) = (0.15f64).sin_cos();
        let q = [c, s, 0.0, 0.0];
        assert!((yaw(q).unwrap() - 0.3).abs() < 1e-12, "{:?}", yaw(q));
        assert_eq!(yaw([0.0; 4]), None);
    }

    #[test]
    fn topic_patterns() {
        let d = TopicPatterns::default();
        assert_eq!(d.robot("/r1/cmd_vel"), Some("r1"));
        assert_eq!(d.robot("/r1/sub/odom"), Some("r1"));
        assert_eq!(d.robot("/cmd_vel"), None);
        assert_eq!(d.robot("r1/cmd_vel"), None);
        assert_eq!(d.robot("//cmd_vel"), None);
        let p: TopicPattern = "/fleet/robot_{robot}/*".parse().unwrap();
        assert_eq!(p.robot("/fleet/robot_7/odom"), Some("7"));
        assert_eq!(p.robot("/fleet/robot_7/a/odom"), None);
        assert_eq!(p.robot("/fleet/robot_/odom"), None);
        let p: TopicPattern = "/**/{robot}/odom".parse().unwrap();
        assert_eq!(p.robot("/a/b/c/odom"), Some("c"));
        // `**` between two slashes still leaves both slashes to match.
        assert_eq!(p.robot("/c/odom"), None);
        let p: TopicPattern = "/{robot}_cmd".parse().unwrap();
        assert_eq!(p.robot("/a_b_cmd"), Some("a_b"));
        let two = TopicPatterns::parse(&["/{robot}/cmd_vel", "/odom_{robot}"]).unwrap();
        assert_eq!(two.robot("/x/cmd_vel"), Some("x"));
        assert_eq!(two.robot("/odom_y"), Some("y"));
        assert_eq!(two.robot("/x/odom"), None);
        assert_eq!(two.to_string(), "`/{robot}/cmd_vel`, `/odom_{robot}`");
        assert_eq!(TopicPatterns::parse::<&str>(&[]).unwrap(), d);
        assert_eq!(
            "/{robot}/**".parse::<TopicPattern>().unwrap(),
            TopicPattern::default()
        );
        for bad in ["/cmd_vel", "/{robot}/{robot}", "/{name}/x", "/{robot"] {
            assert!(bad.parse::<TopicPattern>().is_err(), "{bad}");
        }
        assert_eq!(
            encode::topic_for(&"/{robot}/cmd_vel".parse().unwrap(), "r2"),
            "/r2/cmd_vel"
        );
    }

    /// A bag of two robots, with what the reader must skip and reject. Returns the
    /// observations it must yield under the default pattern.
    fn mixed_bag(path: &std::path::Path, little: bool) -> Vec<Observation> {
        let mut w = Ros2BagWriter::create(path).unwrap();
        let cmd1 = w.add_topic("/r1/cmd_vel", MessageType::Twist).unwrap();
        let odom1 = w.add_topic("/r1/odom", MessageType::Odometry).unwrap();
        let pose2 = w.add_topic("/r2/pose", MessageType::PoseStamped).unwrap();
        let rosout = w
            .add_channel("/rosout", "rcl_interfaces/msg/Log", "uint8 level", "cdr")
            .unwrap();
        let chatter = w
            .add_channel("/r1/chatter", "std_msgs/msg/String", "string data", "cdr")
            .unwrap();
        let wrong = w
            .add_channel("/r3/cmd_vel", TWIST, "", "wrong_format")
            .unwrap();
        let bare = w.add_topic("/cmd_vel", MessageType::Twist).unwrap();
        let t0: i64 = 1_700_000_000_000_000_000;
        let mut want = Vec::new();
        for i in 0..10i64 {
            let t = t0 + i * 100_000_000;
            let lt = u64::try_from(t).unwrap();
            let (v, omega) = (0.1 * i as f64, -0.05 * i as f64);
            let pose = Pose2::new(i as f64, 0.5 * i as f64, 0.1 * i as f64);
            // r1: a command logged at t, then odometry stamped t and logged 1 µs later:
            // one time stamp, so they merge into one observation.
            let stamp = Stamp::from_ns(t);
            let tw = encode::twist(little, [v, 0.0, 0.0], [0.0, 0.0, omega]);
            w.write(cmd1, lt, &tw).unwrap();
            let od = encode::odometry(little, stamp, "odom", "base", &pose, (v, omega));
            w.write(odom1, lt + 1_000, &od).unwrap();
            let mut m = Observation::new("r1", t);
            m.pose = Some(pose);
            m.command = Some(Command { v, omega });
            want.push((m, lt));
            // r1's command only, logged between poses: a command at its log time.
            let mid = lt + 50_000_000;
            w.write(cmd1, mid, &tw).unwrap();
            let mut c = Observation::new("r1", i64::try_from(mid).unwrap());
            c.command = Some(Command { v, omega });
            want.push((c, mid));
            // r2: a pose in the other byte order, stamped t, logged 3 µs later.
            let ps = encode::pose_stamped(!little, stamp, "map", &pose);
            w.write(pose2, lt + 3_000, &ps).unwrap();
            let mut p = Observation::new("r2", t);
            p.pose = Some(pose);
            want.push((p, lt + 3_000));
            w.write(rosout, lt, &[0, 1, 0, 0, 7]).unwrap();
            w.write(chatter, lt, &[0, 1, 0, 0, 1, 0, 0, 0, 0]).unwrap();
            w.write(wrong, lt, &tw).unwrap();
            w.write(bare, lt, &tw).unwrap();
        }
        // A Twist cut short, at the end.
        let tw = encode::twist(little, [1.0, 0.0, 0.0], [0.0; 3]);
        w.write(cmd1, u64::try_from(t0).unwrap() + 2_000_000_000, &tw[..20])
            .unwrap();
        w.finish().unwrap();
        want.sort_by_key(|(_, lt)| *lt);
        want.into_iter().map(|(o, _)| o).collect()
    }

    #[test]
    fn bags_read_as_observations_and_report_what_they_skip() {
        use crate::{open_observations, open_observations_with, Item, ReadOptions};
        let dir = tempfile::tempdir().unwrap();
        for little in [true, false] {
            let path = dir.path().join(format!("bag-{little}.mcap"));
            let want = mixed_bag(&path, little);
            let mut source = open_observations(&path, &ReadOptions::all()).unwrap();
            let items: Vec<Item> = source.by_ref().collect::<crate::Result<_>>().unwrap();
            let (good, bad): (Vec<_>, Vec<_>) = items
                .into_iter()
                .partition(|i| matches!(i, Item::Observation(_)));
            let good: Vec<Observation> = good
                .into_iter()
                .filter_map(|i| match i {
                    Item::Observation(o) => Some(o),
                    Item::Rejected { .. } => None,
                })
                .collect();
            assert_eq!(good.len(), 30);
            for (g, w) in good.iter().zip(&want) {
                assert_eq!((&g.robot, g.t_ns, g.command), (&w.robot, w.t_ns, w.command));
                match (g.pose, w.pose) {
                    (Some(a), Some(b)) => {
                        assert_eq!((a.x, a.y), (b.x, b.y));
                        assert!((a.theta - b.theta).abs() < 1e-12);
                    }
                    (a, b) => assert_eq!(a, b),
                }
            }
            assert_eq!(
                bad,
                vec![Item::Rejected {
                    reason: RejectReason::Cdr {
                        what: "message too short".into()
                    },
                    topic: "/r1/cmd_vel".into(),
                    log_time_ns: 1_700_000_002_000_000_000,
                }]
            );
            let skipped: Vec<(String, u64, String)> = source
                .skipped_channels()
                .into_iter()
                .map(|c| (c.topic, c.messages, c.reason))
                .collect();
            let topics: Vec<(&str, u64)> =
                skipped.iter().map(|(t, n, _)| (t.as_str(), *n)).collect();
            assert_eq!(
                topics,
                vec![
                    ("/cmd_vel", 10),
                    ("/r1/chatter", 10),
                    ("/r3/cmd_vel", 10),
                    ("/rosout", 10)
                ]
            );
            assert!(skipped[0].2.contains("topic pattern"), "{}", skipped[0].2);
            assert!(
                skipped[1].2.contains("std_msgs/msg/String"),
                "{}",
                skipped[1].2
            );
            assert!(skipped[2].2.contains("`wrong_format`"), "{}", skipped[2].2);
            assert!(skipped[3].2.contains("rcl_interfaces/msg/Log"));

            // With a pattern for command topics only, odometry is skipped, and the
            // bare `/cmd_vel` still names no robot.
            let only_cmd = TopicPatterns::parse(&["/{robot}/cmd_vel"]).unwrap();
            let mut source = open_observations_with(&path, &ReadOptions::all(), &only_cmd).unwrap();
            let n = source
                .by_ref()
                .filter(|i| matches!(i, Ok(Item::Observation(_))))
                .count();
            assert_eq!(n, 20, "r1's commands only");
            let skipped = source.skipped_channels();
            assert!(skipped
                .iter()
                .any(|c| c.topic == "/r1/odom" && c.reason.contains("`/{robot}/cmd_vel`")));
        }
    }

    proptest! {
        #[test]
        fn encode_then_decode_round_trips(
            little in any::<bool>(),
            x in -1e6..1e6f64, y in -1e6..1e6f64, theta in -3.1..3.1f64,
            v in -10.0..10.0f64, w in -10.0..10.0f64,
            t_ns in 1i64..i64::from(i32::MAX) * 1_000_000_000,
            frame in "[a-z_/]{0,12}",
        ) {
            let pose = Pose2::new(x, y, theta);
            let stamp = Stamp::from_ns(t_ns);
            let cases = [
                (MessageType::Twist, encode::twist(little, [v, 1.0, 2.0], [3.0, 4.0, w])),
                (MessageType::PoseStamped, encode::pose_stamped(little, stamp, &frame, &pose)),
                (MessageType::Odometry, encode::odometry(little, stamp, &frame, &frame, &pose, (v, w))),
            ];
            for (ty, bytes) in cases {
                let obs = observation("r", ty, 7, &bytes).unwrap();
                if ty == MessageType::Twist {
                    prop_assert_eq!(obs.t_ns, 7);
                    prop_assert_eq!(obs.command, Some(Command { v, omega: w }));
                } else {
                    prop_assert_eq!(obs.t_ns, t_ns);
                    let p = obs.pose.unwrap();
                    prop_assert_eq!((p.x, p.y), (x, y));
                    prop_assert!((p.theta - theta).abs() < 1e-9);
                }
            }
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..800)) {
            for ty in MessageType::ALL {
                let _ = observation("r", ty, 0, &bytes);
            }
        }
    }
}
