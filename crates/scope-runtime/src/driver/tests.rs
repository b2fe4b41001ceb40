//! Unit tests of the driver's helpers.

use super::*;

#[test]
fn view_offsets_follow_the_method() {
    let deg =
        |v: Vec<f32>| -> Vec<i32> { v.iter().map(|r| r.to_degrees().round() as i32).collect() };
    assert_eq!(
        deg(view_offsets(7, 40.0)),
        vec![-120, -80, -40, 40, 80, 120, 0]
    );
    assert_eq!(deg(view_offsets(3, 60.0)), vec![-60, 60, 0]);
    assert_eq!(deg(view_offsets(1, 60.0)), vec![0]);
    assert_eq!(view_offsets(4, 30.0).len(), 4);
}

/// Issue 14, item 4: 7 views at the first step of every subtask (the reference restarts its
/// step counter per subtask), 3 after.
#[test]
fn every_subtask_starts_with_the_wide_look() {
    let r = scope_core::config::RuntimeConfig::default();
    assert_eq!(views_for(0, &r), (7, 40.0));
    assert_eq!(views_for(1, &r), (3, 60.0));
    assert_eq!(views_for(12, &r), (3, 60.0));
}
