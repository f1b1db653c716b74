//! The `rcl_interfaces` parameter services of a node, as rclcpp nodes offer them
//! (`ros2 param list/get/set/describe`, rclpy's parameter client): `list_parameters`,
//! `get_parameters`, `get_parameter_types`, `describe_parameters` (with descriptions, ranges and
//! read-only flags), `set_parameters` and `set_parameters_atomically`.
//!
//! ros2-client 0.12 has built-in parameter services, but its `describe` answers
//! "(description missing, not implemented)" without ranges, and its read-only flag is never
//! set; so the node turns those off and serves this table instead.
//!
//! Most of our parameters are read once at start-up (the graph's shape, seeds, policies): a set
//! is refused with that reason. A parameter declared settable is range- and type-checked, then
//! takes effect at once (the node reads it from the table, e.g. the sim's action timeout).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use ros2_client::parameters::raw;
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParameterTypesRequest,
    GetParameterTypesResponse, GetParametersRequest, GetParametersResponse, ListParametersRequest,
    ListParametersResponse, ListParametersResult, SetParametersAtomicallyResponse,
    SetParametersRequest, SetParametersResponse,
};
use ros2_client::{Name, Node, QosProfile, ServiceMapping, ServiceTypeName};
use tokio::task::JoinHandle;

mod value;

use value::not_set;
pub use value::Value;

/// One declared parameter.
#[derive(Debug, Clone)]
pub struct Declared {
    pub value: Value,
    pub description: String,
    /// Inclusive bounds of a numeric parameter.
    pub range: Option<(f64, f64)>,
    /// Read at start-up only: a set is refused.
    pub read_only: bool,
}

/// What happened to a parameter, for [`ParamTable::on_change`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamChange {
    Declared,
    Set,
}

/// The callback of [`ParamTable::on_change`].
type OnChange = Arc<dyn Fn(&str, &Value, ParamChange) + Send + Sync>;

/// A node's declared parameters, shared by its services and its own code.
#[derive(Clone, Default)]
pub struct ParamTable {
    inner: Arc<Mutex<BTreeMap<String, Declared>>>,
    on_change: Arc<Mutex<Option<OnChange>>>,
}

impl std::fmt::Debug for ParamTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamTable")
            .field("inner", &self.inner)
            .finish_non_exhaustive()
    }
}

impl ParamTable {
    /// Declares `name` with its current value (read once at start-up unless `settable`).
    pub fn declare(
        &self,
        name: &str,
        value: Value,
        description: &str,
        range: Option<(f64, f64)>,
        settable: bool,
    ) {
        self.lock().insert(
            name.to_string(),
            Declared {
                value: value.clone(),
                description: description.to_string(),
                range,
                read_only: !settable,
            },
        );
        self.notify(name, &value, ParamChange::Declared);
    }

    /// Calls `f` (outside the table's lock) whenever a parameter is declared and after each
    /// successful set: the node publishes them on `/parameter_events`, as rclcpp nodes do.
    pub fn on_change(&self, f: impl Fn(&str, &Value, ParamChange) + Send + Sync + 'static) {
        *self.on_change.lock().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(f));
    }

    fn notify(&self, name: &str, value: &Value, change: ParamChange) {
        let f = self
            .on_change
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        if let Some(f) = f {
            f(name, value, change);
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, Declared>> {
        // A panic elsewhere while holding the lock leaves a consistent map (every update is one
        // insert), so a poisoned lock is still usable.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn get(&self, name: &str) -> Option<Value> {
        self.lock().get(name).map(|d| d.value.clone())
    }

    /// The current value of a numeric parameter, `default` if it is not declared as one.
    pub fn f64_or(&self, name: &str, default: f64) -> f64 {
        self.get(name).and_then(|v| v.as_f64()).unwrap_or(default)
    }

    pub fn names(&self) -> Vec<String> {
        self.lock().keys().cloned().collect()
    }

    /// Checks a set without applying it: `Err(reason)` when refused.
    fn check(&self, name: &str, value: &raw::ParameterValue) -> Result<Value, String> {
        let map = self.lock();
        let Some(declared) = map.get(name) else {
            return Err(format!("no parameter `{name}` on this node"));
        };
        if declared.read_only {
            return Err(format!(
                "parameter `{name}` is read-only: it is read once at start-up (set it with -p or a params file)"
            ));
        }
        let want = declared.value.type_code();
        // An integer is accepted for a double, as `ros2 param set x 5` sends one.
        let new = match Value::from_raw(value) {
            Some(Value::Integer(i)) if want == raw::ParameterType::DOUBLE => {
                Value::Double(i as f64)
            }
            Some(v) if v.type_code() == want => v,
            _ => {
                return Err(format!(
                    "parameter `{name}` has type {}, not {}",
                    Value::type_name(want),
                    Value::type_name(value.ptype)
                ))
            }
        };
        if let (Some((lo, hi)), Some(x)) = (declared.range, new.as_f64()) {
            if !(lo..=hi).contains(&x) {
                return Err(format!(
                    "parameter `{name}` = {x} is out of its range [{lo}, {hi}]"
                ));
            }
        }
        Ok(new)
    }

    fn apply(&self, name: &str, value: Value) {
        if let Some(d) = self.lock().get_mut(name) {
            d.value = value;
        }
    }

    /// `set_parameters`: each parameter on its own.
    pub fn set(&self, req: &SetParametersRequest) -> SetParametersResponse {
        let results = req
            .parameter
            .iter()
            .map(|p| match self.check(&p.name, &p.value) {
                Ok(v) => {
                    log::info!("parameter {} set to {v:?}", p.name);
                    self.apply(&p.name, v.clone());
                    self.notify(&p.name, &v, ParamChange::Set);
                    result(Ok(()))
                }
                Err(reason) => {
                    log::warn!("refused to set parameter {}: {reason}", p.name);
                    result(Err(reason))
                }
            })
            .collect();
        SetParametersResponse { results }
    }

    /// `set_parameters_atomically`: all or nothing.
    pub fn set_atomically(&self, req: &SetParametersRequest) -> raw::SetParametersResult {
        let checked: Result<Vec<(String, Value)>, String> = req
            .parameter
            .iter()
            .map(|p| self.check(&p.name, &p.value).map(|v| (p.name.clone(), v)))
            .collect();
        match checked {
            Ok(all) => {
                for (name, v) in &all {
                    self.apply(name, v.clone());
                }
                for (name, v) in &all {
                    self.notify(name, v, ParamChange::Set);
                }
                result(Ok(()))
            }
            Err(reason) => result(Err(reason)),
        }
    }

    pub fn get_many(&self, req: &GetParametersRequest) -> GetParametersResponse {
        let map = self.lock();
        GetParametersResponse {
            values: req
                .names
                .iter()
                .map(|n| map.get(n).map_or_else(not_set, |d| d.value.to_raw()))
                .collect(),
        }
    }

    pub fn types(&self, req: &GetParameterTypesRequest) -> GetParameterTypesResponse {
        let map = self.lock();
        GetParameterTypesResponse {
            values: req
                .names
                .iter()
                .map(|n| {
                    map.get(n)
                        .map_or(raw::ParameterType::NOT_SET, |d| d.value.type_code())
                })
                .collect(),
        }
    }

    pub fn describe(&self, req: &DescribeParametersRequest) -> DescribeParametersResponse {
        let map = self.lock();
        let values = req
            .names
            .iter()
            .map(|n| match map.get(n) {
                Some(d) => {
                    let (integer_range, floating_point_range) = match (&d.value, d.range) {
                        (Value::Integer(_), Some((lo, hi))) => (
                            vec![raw::IntegerRange {
                                from_value: lo as i64,
                                to_value: hi as i64,
                                step: 0,
                            }],
                            Vec::new(),
                        ),
                        (Value::Double(_), Some((lo, hi))) => (
                            Vec::new(),
                            vec![raw::FloatingPointRange {
                                from_value: lo,
                                to_value: hi,
                                step: 0.0,
                            }],
                        ),
                        _ => (Vec::new(), Vec::new()),
                    };
                    raw::ParameterDescriptor {
                        name: n.clone(),
                        r#type: d.value.type_code(),
                        description: d.description.clone(),
                        additional_constraints: if d.read_only {
                            "read once at start-up".to_string()
                        } else {
                            "takes effect at once".to_string()
                        },
                        read_only: d.read_only,
                        dynamic_typing: false,
                        floating_point_range,
                        integer_range,
                    }
                }
                None => raw::ParameterDescriptor {
                    name: n.clone(),
                    r#type: raw::ParameterType::NOT_SET,
                    description: String::new(),
                    additional_constraints: String::new(),
                    read_only: false,
                    dynamic_typing: false,
                    floating_point_range: Vec::new(),
                    integer_range: Vec::new(),
                },
            })
            .collect();
        DescribeParametersResponse { values }
    }

    /// `list_parameters` with rclcpp's semantics for prefixes and depth (depth 0 = unlimited;
    /// names are dotted paths).
    pub fn list(&self, req: &ListParametersRequest) -> ListParametersResponse {
        let within = |rest: &str| req.depth == 0 || (rest.matches('.').count() as u64) < req.depth;
        let mut names = Vec::new();
        let mut prefixes = std::collections::BTreeSet::new();
        for name in self.lock().keys() {
            let listed = if req.prefixes.is_empty() {
                within(name)
            } else {
                req.prefixes.iter().any(|p| {
                    name == p
                        || name
                            .strip_prefix(p.as_str())
                            .and_then(|r| r.strip_prefix('.'))
                            .is_some_and(within)
                })
            };
            if listed {
                if let Some((prefix, _)) = name.rsplit_once('.') {
                    prefixes.insert(prefix.to_string());
                }
                names.push(name.clone());
            }
        }
        ListParametersResponse {
            result: ListParametersResult {
                names,
                prefixes: prefixes.into_iter().collect(),
            },
        }
    }
}

/// Starts the six parameter services of `node` on `table`; the returned task answers them until
/// it is aborted (at shutdown).
pub fn serve(node: &mut Node, table: &ParamTable) -> anyhow::Result<JoinHandle<()>> {
    // rclcpp's service QoS: reliable, volatile, keep-last 10.
    let qos = QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(std::time::Duration::from_millis(100)))
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 });
    let fqn = node.fully_qualified_name();
    let server = |service: &str, ty: &str| -> anyhow::Result<(Name, ServiceTypeName)> {
        let name = Name::new(&fqn, service)
            .map_err(|e| anyhow::anyhow!("service name {fqn}/{service}: {e:?}"))?;
        Ok((name, ServiceTypeName::new("rcl_interfaces", ty)))
    };
    let specs = [
        server("list_parameters", "ListParameters")?,
        server("get_parameters", "GetParameters")?,
        server("get_parameter_types", "GetParameterTypes")?,
        server("describe_parameters", "DescribeParameters")?,
        server("set_parameters", "SetParameters")?,
        server("set_parameters_atomically", "SetParametersAtomically")?,
    ];
    macro_rules! create {
        ($i:expr, $req:ty, $resp:ty) => {{
            let (name, ty) = &specs[$i];
            node.create_server::<$req, $resp>(
                ServiceMapping::Enhanced,
                name,
                ty,
                qos.clone(),
                qos.clone(),
            )
            .map_err(|e| anyhow::anyhow!("creating the parameter service {}: {e:?}", name))?
        }};
    }
    let list = create!(0, ListParametersRequest, ListParametersResponse);
    let get = create!(1, GetParametersRequest, GetParametersResponse);
    let types = create!(2, GetParameterTypesRequest, GetParameterTypesResponse);
    let describe = create!(3, DescribeParametersRequest, DescribeParametersResponse);
    let set = create!(4, SetParametersRequest, SetParametersResponse);
    let atomic = create!(5, SetParametersRequest, SetParametersAtomicallyResponse);
    let t = table.clone();
    Ok(tokio::spawn(async move {
        loop {
            // One request at a time: each answer is a table look-up.
            let sent = tokio::select! {
                r = list.async_receive_request() => match r {
                    Ok((id, req)) => list.async_send_response(id, t.list(&req)).await.map_err(|e| format!("{e:?}")),
                    Err(e) => Err(format!("{e:?}")),
                },
                r = get.async_receive_request() => match r {
                    Ok((id, req)) => get.async_send_response(id, t.get_many(&req)).await.map_err(|e| format!("{e:?}")),
                    Err(e) => Err(format!("{e:?}")),
                },
                r = types.async_receive_request() => match r {
                    Ok((id, req)) => types.async_send_response(id, t.types(&req)).await.map_err(|e| format!("{e:?}")),
                    Err(e) => Err(format!("{e:?}")),
                },
                r = describe.async_receive_request() => match r {
                    Ok((id, req)) => describe.async_send_response(id, t.describe(&req)).await.map_err(|e| format!("{e:?}")),
                    Err(e) => Err(format!("{e:?}")),
                },
                r = set.async_receive_request() => match r {
                    Ok((id, req)) => set.async_send_response(id, t.set(&req)).await.map_err(|e| format!("{e:?}")),
                    Err(e) => Err(format!("{e:?}")),
                },
                r = atomic.async_receive_request() => match r {
                    Ok((id, req)) => atomic
                        .async_send_response(id, SetParametersAtomicallyResponse { result: t.set_atomically(&req) })
                        .await
                        .map_err(|e| format!("{e:?}")),
                    Err(e) => Err(format!("{e:?}")),
                },
            };
            if let Err(e) = sent {
                log::warn!("parameter service: {e}");
            }
        }
    }))
}

fn result(r: Result<(), String>) -> raw::SetParametersResult {
    match r {
        Ok(()) => raw::SetParametersResult {
            successful: true,
            reason: String::new(),
        },
        Err(reason) => raw::SetParametersResult {
            successful: false,
            reason,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> ParamTable {
        let t = ParamTable::default();
        t.declare(
            "episodes",
            Value::Integer(3),
            "episodes to run",
            Some((0.0, 1e9)),
            false,
        );
        t.declare(
            "action_timeout_ms",
            Value::Double(250.0),
            "how long the sim waits",
            Some((0.0, 60_000.0)),
            true,
        );
        t.declare(
            "policy.kind",
            Value::String("random".into()),
            "policy",
            None,
            false,
        );
        t
    }

    fn set_req(name: &str, value: Value) -> SetParametersRequest {
        SetParametersRequest {
            parameter: vec![raw::Parameter {
                name: name.into(),
                value: value.to_raw(),
            }],
        }
    }

    #[test]
    fn sets_are_checked_and_refused_with_reasons() {
        let t = table();
        let r = t.set(&set_req("action_timeout_ms", Value::Integer(400)));
        assert!(r.results[0].successful, "{:?}", r.results[0].reason);
        assert_eq!(t.f64_or("action_timeout_ms", 0.0), 400.0);
        let reason = |name, v| t.set(&set_req(name, v)).results[0].reason.clone();
        assert!(reason("episodes", Value::Integer(5)).contains("read-only"));
        assert!(reason("action_timeout_ms", Value::Double(-1.0)).contains("out of its range"));
        assert!(reason("action_timeout_ms", Value::String("x".into())).contains("type double"));
        assert!(reason("nope", Value::Bool(true)).contains("no parameter `nope`"));
        assert_eq!(t.get("episodes"), Some(Value::Integer(3)));
    }

    #[test]
    fn declarations_and_successful_sets_are_reported() {
        let t = table();
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let s = seen.clone();
        t.on_change(move |name, value, change| {
            s.lock()
                .expect("test lock")
                .push((name.to_string(), value.clone(), change))
        });
        t.declare("seed", Value::Integer(7), "seed", None, false);
        t.set(&set_req("action_timeout_ms", Value::Double(300.0)));
        t.set(&set_req("episodes", Value::Integer(5))); // refused: read-only
        t.set(&set_req("action_timeout_ms", Value::Double(-1.0))); // refused: range
        let got = seen.lock().expect("test lock").clone();
        assert_eq!(
            got,
            vec![
                ("seed".to_string(), Value::Integer(7), ParamChange::Declared),
                (
                    "action_timeout_ms".to_string(),
                    Value::Double(300.0),
                    ParamChange::Set
                ),
            ]
        );
    }

    #[test]
    fn atomic_sets_are_all_or_nothing() {
        let t = table();
        let mut req = set_req("action_timeout_ms", Value::Double(10.0));
        req.parameter
            .extend(set_req("episodes", Value::Integer(1)).parameter);
        assert!(!t.set_atomically(&req).successful);
        assert_eq!(t.f64_or("action_timeout_ms", 0.0), 250.0);
    }

    #[test]
    fn list_describe_and_get() {
        let t = table();
        let all = t.list(&ListParametersRequest {
            prefixes: vec![],
            depth: 0,
        });
        assert_eq!(all.result.names.len(), 3);
        assert_eq!(all.result.prefixes, vec!["policy".to_string()]);
        let top = t.list(&ListParametersRequest {
            prefixes: vec![],
            depth: 1,
        });
        assert_eq!(top.result.names, vec!["action_timeout_ms", "episodes"]);
        let d = t.describe(&DescribeParametersRequest {
            names: vec!["episodes".into(), "action_timeout_ms".into()],
        });
        assert!(d.values[0].read_only && !d.values[1].read_only);
        assert_eq!(d.values[0].integer_range[0].to_value, 1_000_000_000);
        assert_eq!(d.values[1].floating_point_range[0].to_value, 60_000.0);
        let g = t.get_many(&GetParametersRequest {
            names: vec!["episodes".into(), "x".into()],
        });
        assert_eq!(g.values[0].int_value, 3);
        assert_eq!(g.values[1].ptype, raw::ParameterType::NOT_SET);
        assert_eq!(
            Value::from_yaml(&serde_yaml::Value::from(2.5)),
            Some(Value::Double(2.5))
        );
    }
}
