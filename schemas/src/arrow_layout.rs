//! The Arrow layout of every record table, pinned: column names and order, data types
//! (nested fields included), nullability and schema metadata. Files written by one
//! build are read by another and by pyarrow, so a change here is a change of the file
//! format and needs a new schema version.

use std::fmt::Write;

use arrow::datatypes::{DataType, Field};

use crate::{
    ArrowRecord, Assignment, Coherence, Event, Observation, Percept, PlanStep, PoseRecord,
};

/// A field spelled out in full: name, nullability, data type, with nested fields (list
/// items, struct children) the same way, and any field metadata.
fn field(f: &Field) -> String {
    let nullable = if f.is_nullable() {
        "nullable"
    } else {
        "non-null"
    };
    let data_type = match f.data_type() {
        DataType::List(item) => format!("List<{}>", field(item)),
        DataType::LargeList(item) => format!("LargeList<{}>", field(item)),
        DataType::Struct(children) => {
            let children: Vec<String> = children.iter().map(|c| field(c)).collect();
            format!("Struct{{{}}}", children.join(", "))
        }
        other => format!("{other:?}"),
    };
    let mut metadata: Vec<_> = f.metadata().iter().collect();
    metadata.sort();
    let metadata = if metadata.is_empty() {
        String::new()
    } else {
        format!(" {metadata:?}")
    };
    format!("{:?} {nullable} {data_type}{metadata}", f.name())
}

/// One section per table: `# name`, the sorted schema metadata, one line per field, and
/// the fields' `Debug` form.
fn describe<T: ArrowRecord>(out: &mut String) {
    let schema = T::schema();
    let _ = writeln!(out, "# {}", T::NAME);
    let mut metadata: Vec<_> = schema.metadata().iter().collect();
    metadata.sort();
    for (k, v) in metadata {
        let _ = writeln!(out, "metadata {k} = {v}");
    }
    for f in schema.fields() {
        let _ = writeln!(out, "{}", field(f));
    }
    // Arrow's own rendering as well, which leaves out defaults such as a list item's
    // name `item` but shows any other attribute a field may carry.
    let _ = writeln!(out, "debug {:?}", schema.fields());
}

fn layout() -> String {
    let mut out = String::new();
    describe::<Observation>(&mut out);
    describe::<PoseRecord>(&mut out);
    describe::<Percept>(&mut out);
    describe::<Event>(&mut out);
    describe::<Coherence>(&mut out);
    describe::<Assignment>(&mut out);
    describe::<PlanStep>(&mut out);
    out
}

#[test]
fn every_table_keeps_its_layout() {
    let expected = include_str!("../tests/data/arrow_layout.txt");
    let found = layout();
    if found != expected {
        for (i, (f, e)) in found.lines().zip(expected.lines()).enumerate() {
            if f != e {
                eprintln!("line {}:\n  expected {e}\n  found    {f}", i + 1);
            }
        }
        panic!("the Arrow layout changed; found:\n{found}");
    }
}
