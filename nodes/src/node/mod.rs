//! What every GMAH-ROS node process shares: command line and parameters, the logger, the DDS
//! context and ros2-client node with its spinner on tokio, subscriptions forwarded into one
//! inbox channel, rosout logging, the parameter services (crate::param_server), clean
//! shutdown on SIGINT/SIGTERM (readers, node and context dropped in order, so peers see the node
//! leave instead of waiting out its lease), and the liveness watchdog that ends a node whose DDS
//! threads died (so the launcher respawns it).

mod reader_watch;
mod setup;
mod watchdog;

use std::sync::{Arc, Mutex};

use anyhow::Context as _;
use gmah_msgs::RosMessage;
use ros2_client::rosout::RosoutRaw;
use ros2_client::{
    Context, MessageInfo, MessageTypeName, Name, Node, NodeLoggingHandle, NodeName, NodeOptions,
    Publisher, QosProfile,
};
use tokio::signal::unix::{signal, Signal, SignalKind};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

pub use reader_watch::ReaderWatch;
pub use setup::NodeSetup;
pub use watchdog::{check_dds_threads, dds_thread_counts, EXIT_DDS_DEAD};

use crate::param_server::{ParamChange, ParamTable, Value};
use crate::transport::{make_context, NetworkScope};
use watchdog::Watchdog;

/// SIGINT / SIGTERM, registered at start-up so a signal during set-up is not fatal either.
pub struct Shutdown {
    int: Signal,
    term: Signal,
}

impl Shutdown {
    pub fn register() -> anyhow::Result<Shutdown> {
        Ok(Shutdown {
            int: signal(SignalKind::interrupt()).context("installing the SIGINT handler")?,
            term: signal(SignalKind::terminate()).context("installing the SIGTERM handler")?,
        })
    }

    /// Resolves with the signal's name when one arrives.
    pub async fn recv(&mut self) -> &'static str {
        tokio::select! {
            _ = self.int.recv() => "SIGINT",
            _ = self.term.recv() => "SIGTERM",
        }
    }
}

/// Logs to the process log and, when enabled, to `/rosout` (rare events only: rejections,
/// timeouts, episode summaries; never per step).
#[derive(Clone)]
pub struct NodeLog {
    rosout: Option<std::sync::Arc<NodeLoggingHandle>>,
}

impl NodeLog {
    pub fn log(&self, level: log::Level, msg: &str) {
        log::log!(level, "{msg}");
        if let Some(handle) = &self.rosout {
            let ros_level = match level {
                log::Level::Error => ros2_client::ros2::LogLevel::Error,
                log::Level::Warn => ros2_client::ros2::LogLevel::Warn,
                log::Level::Info => ros2_client::ros2::LogLevel::Info,
                log::Level::Debug | log::Level::Trace => ros2_client::ros2::LogLevel::Debug,
            };
            handle.rosout_raw(
                ros2_client::builtin_interfaces::Time::now(),
                ros_level,
                handle.base_name(),
                msg,
                file!(),
                "gmah_nodes",
                line!(),
            );
        }
    }
    pub fn info(&self, msg: &str) {
        self.log(log::Level::Info, msg)
    }
    pub fn warn(&self, msg: &str) {
        self.log(log::Level::Warn, msg)
    }
    pub fn error(&self, msg: &str) {
        self.log(log::Level::Error, msg)
    }
}

/// A received sample, or the reason it could not be decoded.
pub type Received<M> = Result<(M, MessageInfo), String>;

/// A live ROS 2 node: DDS context, ros2-client node, spinner task and subscription readers.
pub struct RosNode {
    pub setup: NodeSetup,
    pub log: NodeLog,
    /// The parameters the node's parameter services serve (every resolved parameter, declared
    /// read-only with a generic description until the node declares it properly).
    pub params: ParamTable,
    /// Behind a lock so `&self` methods can reach it (matched counts, publisher counts).
    node: Arc<Mutex<Option<Node>>>,
    context: Option<Context>,
    spinner: Option<JoinHandle<()>>,
    watchdog: Option<Watchdog>,
    readers: Vec<JoinHandle<()>>,
}

impl RosNode {
    /// Joins the DDS domain and starts the spinner (needs a tokio runtime).
    pub fn start(setup: NodeSetup) -> anyhow::Result<RosNode> {
        let interfaces: Vec<String> = setup.params.get_or("network_interfaces", Vec::new())?;
        let scope = NetworkScope::from_param(&interfaces)?;
        let context = make_context(setup.domain, &scope)?;
        let rosout = !setup.args.disable_rosout;
        let node_name = NodeName::new(&setup.namespace, &setup.name)
            .map_err(|e| anyhow::anyhow!("node name {}: {e:?}", setup.fqn()))?;
        let mut node = context
            .new_node(
                node_name,
                NodeOptions::new()
                    .enable_rosout(rosout)
                    // ros2-client's own parameter services describe nothing; ours
                    // (crate::param_server) serve descriptions, ranges and read-only flags.
                    .start_parameter_services(false)
                    // Its parameter store only mirrors our table, to publish
                    // `/parameter_events` (see below); our table does the checking.
                    .allow_undeclared_parameters(true),
            )
            .map_err(|e| anyhow::anyhow!("creating node {}: {e:?}", setup.fqn()))?;
        let spinner = node
            .spinner()
            .map_err(|e| anyhow::anyhow!("creating the spinner: {e:?}"))?;
        let fqn = setup.fqn();
        let spinner = tokio::spawn(async move {
            if let Err(e) = spinner.spin().await {
                log::error!("spinner of {fqn} stopped: {e:?}");
            }
        });
        let log = NodeLog {
            rosout: rosout.then(|| std::sync::Arc::new(node.logging_handle())),
        };
        let node = Arc::new(Mutex::new(Some(node)));
        let params = ParamTable::default();
        // Declarations and successful sets go to ros2-client's store, whose writer publishes
        // them as rcl_interfaces/msg/ParameterEvent on /parameter_events (new_parameters on
        // declaration, changed_parameters on a set), as rclcpp nodes do.
        let weak = Arc::downgrade(&node);
        params.on_change(move |name, value, change| {
            let Some(node) = weak.upgrade() else { return };
            let guard = node.lock().unwrap_or_else(|e| e.into_inner());
            let Some(n) = guard.as_ref() else { return };
            // A node re-declares a parameter with its description: not a new event.
            if change == ParamChange::Declared && n.has_parameter(name) {
                return;
            }
            if let Err(e) = n.set_parameter(name, value.to_ros()) {
                log::warn!("parameter event of {name} not published: {e}");
            }
        });
        params.declare(
            "use_sim_time",
            Value::Bool(false),
            "ROS 2's simulated-clock switch; these nodes always use the wall clock",
            None,
            false,
        );
        for (name, value) in setup.params.iter() {
            if let Some(value) = Value::from_yaml(value) {
                params.declare(name, value, "set at start-up", None, false);
            }
        }
        let readers = {
            let mut guard = node.lock().unwrap_or_else(|e| e.into_inner());
            let n = guard.as_mut().context("the node was just created")?;
            vec![crate::param_server::serve(n, &params)?]
        };
        log::debug!(
            "{} on domain {} ({scope:?}); parameters: {}",
            setup.fqn(),
            setup.domain,
            setup.params.describe()
        );
        let watchdog = Some(Watchdog::start(setup.fqn()));
        Ok(RosNode {
            setup,
            log,
            params,
            node,
            context: Some(context),
            spinner: Some(spinner),
            watchdog,
            readers,
        })
    }

    /// Runs `f` on the ros2-client node (e.g. for matched-count queries).
    pub fn with_node<R>(&self, f: impl FnOnce(&mut Node) -> R) -> R {
        // The lock is only held for short synchronous calls; a panic inside one leaves the node
        // as usable as before.
        let mut guard = self.node.lock().unwrap_or_else(|e| e.into_inner());
        f(guard.as_mut().expect("the node lives until shutdown"))
    }

    /// Readers matched with this node's writers on `topic`.
    pub fn topic_subscription_count(&self, topic: &str) -> usize {
        self.with_node(|n| n.subscription_count(topic))
    }

    /// Writers matched with this node's readers on `topic`.
    pub fn topic_publisher_count(&self, topic: &str) -> usize {
        self.with_node(|n| n.publisher_count(topic))
    }

    fn topic(
        &mut self,
        name: &str,
        type_name: &str,
        qos: &QosProfile,
    ) -> anyhow::Result<(String, ros2_client::dds::rustdds::Topic)> {
        self.topic_of(name, gmah_msgs::PACKAGE, type_name, qos)
    }

    fn topic_of(
        &mut self,
        name: &str,
        package: &str,
        type_name: &str,
        qos: &QosProfile,
    ) -> anyhow::Result<(String, ros2_client::dds::rustdds::Topic)> {
        let full = self.setup.topic(name);
        let ros_name =
            Name::parse(&full).map_err(|e| anyhow::anyhow!("topic name `{full}`: {e:?}"))?;
        let topic = self
            .with_node(|n| n.create_topic(&ros_name, MessageTypeName::new(package, type_name), qos))
            .with_context(|| format!("creating topic {full}"))?;
        Ok((full, topic))
    }

    /// A publisher on `name` (resolved under the namespace, remapped).
    pub fn publisher<M: RosMessage>(
        &mut self,
        name: &str,
        qos: QosProfile,
    ) -> anyhow::Result<Publisher<M>> {
        self.publisher_as::<M>(name, M::NAME, qos)
    }

    /// A publisher of any serde type under the `gmah_msgs` type name `type_name` (tools and
    /// tests: e.g. deliberately malformed samples).
    pub fn publisher_as<M: serde::Serialize>(
        &mut self,
        name: &str,
        type_name: &str,
        qos: QosProfile,
    ) -> anyhow::Result<Publisher<M>> {
        let (full, topic) = self.topic(name, type_name, &qos)?;
        self.with_node(|n| n.create_publisher(&topic, Some(qos)))
            .with_context(|| format!("creating a publisher on {full}"))
    }

    /// A publisher of a standard ROS 2 type, `ros_type` as `pkg/msg/Type` (e.g. the
    /// visualization messages of [`crate::viz`]).
    pub fn publisher_ros<M: serde::Serialize>(
        &mut self,
        name: &str,
        ros_type: &str,
        qos: QosProfile,
    ) -> anyhow::Result<Publisher<M>> {
        let (package, type_name) = match ros_type.split('/').collect::<Vec<_>>()[..] {
            [package, "msg", type_name] => (package, type_name),
            _ => anyhow::bail!("`{ros_type}` is not a `pkg/msg/Type` name"),
        };
        let (full, topic) = self.topic_of(name, package, type_name, &qos)?;
        self.with_node(|n| n.create_publisher(&topic, Some(qos)))
            .with_context(|| format!("creating a publisher on {full}"))
    }

    /// Subscribes to `name` and forwards every sample (or decoding failure) into `inbox`,
    /// wrapped by `wrap`. Returns the resolved topic name.
    pub fn subscribe<M, E, F>(
        &mut self,
        name: &str,
        qos: QosProfile,
        inbox: mpsc::UnboundedSender<E>,
        wrap: F,
    ) -> anyhow::Result<String>
    where
        M: RosMessage,
        E: Send + 'static,
        F: Fn(Received<M>) -> E + Send + 'static,
    {
        let (full, reader) = self.start_reader(name, qos, inbox, wrap)?;
        self.readers.push(reader);
        Ok(full)
    }

    /// [`RosNode::subscribe`] for a subscription the caller ends: dropping the returned
    /// [`Reader`] ends its task and with it the DDS reader.
    pub fn subscribe_until_dropped<M, E, F>(
        &mut self,
        name: &str,
        qos: QosProfile,
        inbox: mpsc::UnboundedSender<E>,
        wrap: F,
    ) -> anyhow::Result<(String, Reader)>
    where
        M: RosMessage,
        E: Send + 'static,
        F: Fn(Received<M>) -> E + Send + 'static,
    {
        let (full, reader) = self.start_reader(name, qos, inbox, wrap)?;
        Ok((full, Reader(reader)))
    }

    fn start_reader<M, E, F>(
        &mut self,
        name: &str,
        qos: QosProfile,
        inbox: mpsc::UnboundedSender<E>,
        wrap: F,
    ) -> anyhow::Result<(String, tokio::task::JoinHandle<()>)>
    where
        M: RosMessage,
        E: Send + 'static,
        F: Fn(Received<M>) -> E + Send + 'static,
    {
        let (full, topic) = self.topic(name, M::NAME, &qos)?;
        let subscription = self
            .with_node(|n| n.create_subscription::<M>(&topic, Some(qos)))
            .with_context(|| format!("subscribing to {full}"))?;
        let reader = tokio::spawn(async move {
            loop {
                let item = subscription
                    .async_take()
                    .await
                    .map_err(|e| format!("{e:?}"));
                if inbox.send(wrap(item)).is_err() {
                    break; // the node is shutting down
                }
            }
        });
        Ok((full, reader))
    }

    /// Readers matched with `publisher` (for start-up handshakes and tests). ros2-client logs
    /// an error on each call made before a first reader has matched; to ask once a step
    /// whether anyone listens, use a [`ReaderWatch`].
    pub fn subscription_count<M: serde::Serialize>(&self, publisher: &Publisher<M>) -> usize {
        self.with_node(|n| publisher.get_subscription_count(n))
    }

    /// Drops readers, node and context in order and waits for the spinner to stop.
    pub async fn shutdown(mut self) {
        // Stop watching before the DDS threads end on purpose.
        drop(self.watchdog.take());
        for reader in self.readers.drain(..) {
            reader.abort();
            let _ = reader.await;
        }
        // Dropping the node tells the spinner to stop (stopping it first as well would
        // overfill the spinner's one-slot stop channel).
        drop(self.node.lock().unwrap_or_else(|e| e.into_inner()).take());
        if let Some(spinner) = self.spinner.take() {
            let _ = tokio::time::timeout(std::time::Duration::from_secs(2), spinner).await;
        }
        drop(self.context.take());
    }
}

/// A subscription's reader task ([`RosNode::subscribe_until_dropped`]); dropping it ends the
/// task, which drops the DDS reader.
pub struct Reader(tokio::task::JoinHandle<()>);

impl Drop for Reader {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Publishes, logging (not failing) when the send window stays full. With recording on
/// (`GMAH_RECORD_DIR`, see [`crate::tap`]) a copy of the sample goes to this node's recording
/// thread once it is on the wire.
pub fn publish<M: RosMessage>(publisher: &Publisher<M>, topic: &str, msg: M) {
    let recorded = crate::tap::is_on().then(|| msg.clone());
    if let Err(e) = publisher.publish(msg) {
        log::warn!("publishing on {topic} failed: {e:?}");
    }
    if let Some(msg) = recorded {
        crate::tap::tap(topic, msg);
    }
}

/// The `main` of every node binary: parse the command line, set up the logger, run `run` on a
/// single-threaded tokio runtime (the lockstep is sequential; RustDDS has its own threads), and
/// turn an error into a message and a non-zero exit code.
pub fn node_main<F, Fut>(
    default_namespace: &str,
    default_name: &str,
    run: F,
) -> std::process::ExitCode
where
    F: FnOnce(NodeSetup, Shutdown) -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<()>> + Send + 'static,
{
    // Batch-1 inference is overhead-bound: one thread beats a pool on these sizes (SPEC 4.5),
    // and five processes share two cores. Set before any thread exists; RAYON_NUM_THREADS in
    // the environment still wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let args: Vec<String> = std::env::args().skip(1).collect();
    let setup = match NodeSetup::from_args(default_namespace, default_name, args) {
        Ok(setup) => setup,
        Err(e) => {
            eprintln!("[ERROR] [{default_namespace}{default_name}]: {e:#}");
            return std::process::ExitCode::from(2);
        }
    };
    setup.init_logger();
    match crate::tap::start_from_env(&setup.fqn()) {
        Ok(Some(path)) => log::info!("recording what this node publishes to {}", path.display()),
        Ok(None) => {}
        Err(e) => {
            log::error!("{e:#}");
            return std::process::ExitCode::FAILURE;
        }
    }
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            log::error!("cannot start the tokio runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async move {
        let shutdown = Shutdown::register()?;
        // A spawned task, not the future `block_on` polls: waking that future always writes
        // the runtime's eventfd (tokio's current-thread scheduler unparks its driver even from
        // its own thread), and the subscription readers wake it with every sample; a spawned
        // task woken by another on the same thread is queued without a system call (issue 18).
        match tokio::spawn(run(setup, shutdown)).await {
            Ok(result) => result,
            Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
            Err(e) => Err(anyhow::anyhow!("the node's task was cancelled: {e}")),
        }
    });
    crate::tap::finish();
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            log::error!("{e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// For the command-line tools: `gmah-topic echo ... | head` must end quietly like other tools
/// when the reader goes away, not panic in `println!`. Restores the default SIGPIPE action, which
/// the Rust runtime sets to "ignore". Call first thing in `main`.
pub fn die_quietly_on_closed_pipe() {
    use nix::sys::signal::{signal, SigHandler, Signal};
    // SAFETY: called before any other thread exists; SIG_DFL installs no handler code.
    unsafe {
        let _ = signal(Signal::SIGPIPE, SigHandler::SigDfl);
    }
}

/// Median and 99th percentile of a sample (nearest rank), `(0, 0)` when empty.
pub fn median_p99(values: &mut [f32]) -> (f32, f32) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    values.sort_by(f32::total_cmp);
    let rank = |q: f64| {
        let r = (q * values.len() as f64).ceil() as usize;
        values[r.clamp(1, values.len()) - 1]
    };
    (rank(0.5), rank(0.99))
}
