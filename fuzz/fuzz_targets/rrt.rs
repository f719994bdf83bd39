//! RRT: any obstacles, support, start, goal and parameters end (caps) with a result or an error.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tenext_core::{plan_rrt, KdTree, RrtParams, Support, SupportParams};

include!("common.rs");

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let mut p = RrtParams::default();
    p.step = f64::from(b.f32());
    p.robot_radius = f64::from(b.f32());
    p.goal_bias = f64::from(b.u8()) / 255.0;
    p.max_iterations = usize::from(b.u8()) * 8;
    p.star = b.u8() & 1 == 1;
    p.shortcut = b.u8() & 1 == 1;
    p.seed = u64::from(b.u8());
    let start = [f64::from(b.f32()), f64::from(b.f32())];
    let goal = [f64::from(b.f32()), f64::from(b.f32())];
    let mut obstacles = Vec::new();
    let mut ground = Vec::new();
    while !b.is_empty() && obstacles.len() + ground.len() < 1024 {
        let x = f64::from(b.i32() % 2000) / 100.0;
        let y = f64::from(b.i32() % 2000) / 100.0;
        if b.u8() % 4 == 0 { obstacles.push([x, y]) } else { ground.push([x, y, 0.0]) }
    }
    let (Ok(tree), Ok(support)) = (KdTree::<2>::new(&obstacles), Support::new(&ground, SupportParams::default())) else {
        return;
    };
    if let Ok(res) = plan_rrt(&tree, &support, start, goal, &p) {
        if res.success {
            assert!(res.path.len() >= 2);
        }
    }
});
