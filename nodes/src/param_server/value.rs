//! A parameter's value in the types ROS 2 parameters have, and its wire forms
//! (`rcl_interfaces/msg/ParameterValue`, ros2-client's `ParameterValue`).

use ros2_client::parameters::raw;

/// A parameter's value, in the types ROS 2 parameters have.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Integer(i64),
    Double(f64),
    String(String),
    StringArray(Vec<String>),
}

impl Value {
    pub(super) fn type_code(&self) -> u8 {
        match self {
            Value::Bool(_) => raw::ParameterType::BOOL,
            Value::Integer(_) => raw::ParameterType::INTEGER,
            Value::Double(_) => raw::ParameterType::DOUBLE,
            Value::String(_) => raw::ParameterType::STRING,
            Value::StringArray(_) => raw::ParameterType::STRING_ARRAY,
        }
    }

    pub(super) fn type_name(code: u8) -> &'static str {
        match code {
            raw::ParameterType::NOT_SET => "not set",
            raw::ParameterType::BOOL => "bool",
            raw::ParameterType::INTEGER => "integer",
            raw::ParameterType::DOUBLE => "double",
            raw::ParameterType::STRING => "string",
            raw::ParameterType::BYTE_ARRAY => "byte array",
            raw::ParameterType::BOOL_ARRAY => "bool array",
            raw::ParameterType::INTEGER_ARRAY => "integer array",
            raw::ParameterType::DOUBLE_ARRAY => "double array",
            raw::ParameterType::STRING_ARRAY => "string array",
            _ => "unknown",
        }
    }

    pub(super) fn to_raw(&self) -> raw::ParameterValue {
        let mut v = not_set();
        v.ptype = self.type_code();
        match self {
            Value::Bool(b) => v.boolean_value = *b,
            Value::Integer(i) => v.int_value = *i,
            Value::Double(d) => v.double_value = *d,
            Value::String(s) => v.string_value = s.clone(),
            Value::StringArray(a) => v.string_array = a.clone(),
        }
        v
    }

    pub(super) fn from_raw(v: &raw::ParameterValue) -> Option<Value> {
        Some(match v.ptype {
            raw::ParameterType::BOOL => Value::Bool(v.boolean_value),
            raw::ParameterType::INTEGER => Value::Integer(v.int_value),
            raw::ParameterType::DOUBLE => Value::Double(v.double_value),
            raw::ParameterType::STRING => Value::String(v.string_value.clone()),
            raw::ParameterType::STRING_ARRAY => Value::StringArray(v.string_array.clone()),
            _ => return None,
        })
    }

    /// From a params-file / `-p` value (YAML), as rcl types it.
    pub fn from_yaml(v: &serde_yaml::Value) -> Option<Value> {
        match v {
            serde_yaml::Value::Bool(b) => Some(Value::Bool(*b)),
            serde_yaml::Value::Number(n) if n.is_i64() => n.as_i64().map(Value::Integer),
            serde_yaml::Value::Number(n) => n.as_f64().map(Value::Double),
            serde_yaml::Value::String(s) => Some(Value::String(s.clone())),
            serde_yaml::Value::Sequence(items) => items
                .iter()
                .map(|i| i.as_str().map(String::from))
                .collect::<Option<Vec<_>>>()
                .map(Value::StringArray),
            _ => None,
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Double(d) => Some(*d),
            Value::Integer(i) => Some(*i as f64),
            _ => None,
        }
    }
}

pub(super) fn not_set() -> raw::ParameterValue {
    raw::ParameterValue {
        ptype: raw::ParameterType::NOT_SET,
        boolean_value: false,
        int_value: 0,
        double_value: 0.0,
        string_value: String::new(),
        byte_array: Vec::new(),
        bool_array: Vec::new(),
        int_array: Vec::new(),
        double_array: Vec::new(),
        string_array: Vec::new(),
    }
}

impl Value {
    /// The value as ros2-client's parameter store holds it (the node's `/parameter_events`).
    pub fn to_ros(&self) -> ros2_client::ParameterValue {
        match self {
            Value::Bool(b) => ros2_client::ParameterValue::Boolean(*b),
            Value::Integer(i) => ros2_client::ParameterValue::Integer(*i),
            Value::Double(d) => ros2_client::ParameterValue::Double(*d),
            Value::String(s) => ros2_client::ParameterValue::String(s.clone()),
            Value::StringArray(a) => ros2_client::ParameterValue::StringArray(a.clone()),
        }
    }
}
