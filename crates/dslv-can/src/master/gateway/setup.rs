//! The gateway's start-up: boot-up, the SDO configuration script of each drive and the
//! navigation node, NMT start.

use super::*;

impl Gateway {
    pub(super) fn on_nav_sdo_step(&mut self, now: Duration, step: crate::protocol::sdo::SdoStep) {
        if let Some(f) = step.send {
            self.out.push(f);
        }
        match step.done {
            None => {}
            Some(Err(e)) => self.fail_setup(now, e),
            Some(Ok(_)) => {
                self.nav.sdo = None;
                self.nav.configured = true;
                self.nav.watch_from = Some(now);
                if self.phase == Phase::Configure && self.drives.iter().all(|d| d.configured) {
                    self.start_drives(now);
                }
            }
        }
    }

    pub(super) fn restart_config(&mut self, now: Duration, i: usize) {
        let timeout = self.cfg.sdo_timeout();
        let d = &mut self.drives[i];
        d.restart_pending = false;
        d.sdo = SdoClient::new(d.node, timeout);
        self.next_sdo(now, i);
    }

    pub(super) fn on_sdo_step(
        &mut self,
        now: Duration,
        i: usize,
        step: crate::protocol::sdo::SdoStep,
    ) {
        if let Some(f) = step.send {
            self.out.push(f);
        }
        if self.phase == Phase::Stopping {
            match step.done {
                Some(done) if self.drives[i].farewell_pending => {
                    self.drives[i].farewell_pending = false;
                    self.on_farewell_sdo(now, i, done);
                }
                // A configuration request answered after the stop began: nothing to do.
                _ => {}
            }
            if self.halt.step == StopStep::Farewell && !self.drives[i].farewell_pending {
                self.next_farewell(now, i);
            }
            return;
        }
        if self.drives[i].restart_pending {
            // Whatever ended the request from before the boot-up (its late answer, an
            // abort, a timeout) no longer matters: start the configuration again.
            if step.done.is_some() {
                self.restart_config(now, i);
            }
            return;
        }
        match step.done {
            None => {}
            Some(Err(CanError::Sdo(SdoError::Abort {
                index: 0x60A9,
                subindex: 0,
                code: SdoAbortCode::NO_OBJECT | SdoAbortCode::NO_SUBINDEX,
                ..
            }))) => {
                // No SI unit object: velocity actual is in the configured unit.
                let d = &mut self.drives[i];
                d.velocity_rpm_per_unit = self.cfg.drive.velocity_unit_rpm;
                d.si_unit_velocity = None;
                self.next_sdo(now, i);
            }
            Some(Err(e)) => self.fail_setup(now, e),
            Some(Ok(done)) => {
                if let Err(e) = self.on_sdo_done(now, i, &done) {
                    self.fail_setup(now, e);
                    return;
                }
                self.next_sdo(now, i);
            }
        }
    }

    pub(super) fn on_sdo_done(
        &mut self,
        now: Duration,
        i: usize,
        done: &SdoDone,
    ) -> Result<(), CanError> {
        let d = &mut self.drives[i];
        match done.op.object() {
            (0x1000, 0) => {
                let v = done.as_u32();
                if v & 0xFFFF != PROFILE_402 {
                    return Err(CanError::DriveUnsuitable {
                        node: d.node,
                        reason: format!("device type {v:#010x} is not a CiA 402 drive"),
                    });
                }
            }
            (0x1008, 0) => d.name = done.as_text(),
            (0x6076, 0) => {
                let v = done.as_u32();
                if v == 0 {
                    return Err(CanError::DriveUnsuitable {
                        node: d.node,
                        reason: "motor rated torque 0x6076 is 0".into(),
                    });
                }
                d.rated_mnm = v;
            }
            (0x60A9, 0) => {
                let v = done.as_u32();
                d.velocity_rpm_per_unit =
                    velocity_unit_rpm(v).map_err(|reason| CanError::DriveUnsuitable {
                        node: d.node,
                        reason,
                    })?;
                d.si_unit_velocity = Some(v);
            }
            (0x1017, 0) => d.heartbeat_watch_from = Some(now),
            _ => {}
        }
        Ok(())
    }

    pub(super) fn next_sdo(&mut self, now: Duration, i: usize) {
        if self.phase != Phase::Configure {
            return;
        }
        let d = &mut self.drives[i];
        if d.next_op >= d.script.len() {
            d.configured = true;
            if self.drives.iter().all(|d| d.configured) && self.nav.configured {
                self.start_drives(now);
            }
            return;
        }
        let op = d.script[d.next_op];
        d.next_op += 1;
        match d.sdo.start(now, op) {
            Ok(f) => self.out.push(f),
            Err(e) => self.fail_setup(now, e),
        }
    }

    pub(super) fn start_drives(&mut self, now: Duration) {
        tracing::info!("drives configured; NMT start");
        for d in &self.drives {
            self.out.push(
                Message::Nmt {
                    command: NmtCommand::Start,
                    node: Some(d.node),
                }
                .encode(),
            );
        }
        if let Some(n) = self.nav.node {
            self.out.push(
                Message::Nmt {
                    command: NmtCommand::Start,
                    node: Some(n),
                }
                .encode(),
            );
        }
        self.phase = Phase::Enable;
        self.phase_since = now;
        // Heartbeat at once: the drives' consumers (0x1016) start at the first one.
        self.next_heartbeat = now;
        for d in &mut self.drives {
            d.state_since = (d.state(), now);
        }
        self.next_cycle = now;
    }

    pub(super) fn poll_boot(&mut self, now: Duration) {
        let timeout = Duration::from_millis(u64::from(self.cfg.timing.boot_timeout_ms));
        let nav_ok = self.nav.node.is_none() || self.nav.booted;
        if self.drives.iter().all(|d| d.booted) && nav_ok && now >= self.last_bootup + BOOT_SETTLE {
            tracing::info!("boot-up received; configuring over SDO");
            self.phase = Phase::Configure;
            self.phase_since = now;
            let nav_hb = self.cfg.timing.navigation_heartbeat_ms;
            if let Some(n) = self.nav.node
                && nav_hb > 0
            {
                // The navigation node's only configuration: its heartbeat producer.
                let mut c = SdoClient::new(n, self.cfg.sdo_timeout());
                match c.start(now, SdoOp::write_u16(0x1017, 0, nav_hb)) {
                    Ok(f) => self.out.push(f),
                    Err(e) => {
                        self.fail_setup(now, e);
                        return;
                    }
                }
                self.nav.sdo = Some(c);
            }
            for i in 0..2 {
                self.next_sdo(now, i);
            }
            return;
        }
        if now >= self.phase_since + timeout {
            let node = self
                .drives
                .iter()
                .find(|d| !d.booted)
                .map(|d| d.node)
                .or(self.nav.node)
                .unwrap_or(NodeId::MIN);
            self.fail_setup(now, CanError::NoBootUp { node, timeout });
        }
    }
}

/// The SDO writes and reads that configure one drive in pre-operational (CiA 301 PDO
/// remapping: disable, clear count, write entries, set count, enable).
pub(crate) fn configuration_script(cfg: &GatewayConfig, node: NodeId) -> Vec<SdoOp> {
    let n = u32::from(node.get());
    let t = &cfg.timing;
    let sync_type: u8 = 1;
    let velocity = cfg.drive.command_mode() == CommandMode::Velocity;
    // Cyclic synchronous modes (torque 10, velocity 9) latch the RPDO at SYNC.
    let cyclic = velocity || cfg.drive.torque_mode == TorqueMode::CyclicSynchronous;
    let rpdo_type: u8 = if cyclic { 1 } else { 255 };
    let (mode, target): (u8, SdoOp) = if velocity {
        (MODE_CSV as u8, SdoOp::write_u32(0x60FF, 0, 0))
    } else {
        (
            cfg.drive.torque_mode.code() as u8,
            SdoOp::write_u16(0x6071, 0, 0),
        )
    };
    let cycle_ms = (cfg.timing.cycle_period_us / 1000).clamp(1, 255) as u8;
    let mut s = vec![
        SdoOp::read(0x1000, 0),
        SdoOp::read(0x1008, 0),
        SdoOp::read(0x6076, 0),
        // SI unit of velocity actual; a drive without it aborts (0x06020000) and the
        // configured drive.velocity_unit_rpm applies.
        SdoOp::read(0x60A9, 0),
        // Max torque: the target torque's limit, in velocity mode the speed loop's.
        SdoOp::write_u16(0x6072, 0, cfg.drive.torque_limit_permille),
        target,
        SdoOp::write_u8(0x6060, 0, mode),
    ];
    if cyclic {
        s.push(SdoOp::write_u8(0x60C2, 1, cycle_ms));
        s.push(SdoOp::write_u8(0x60C2, 2, (-3i8) as u8));
    }
    s.extend([
        // Synchronous window: a conforming drive sends no synchronous TPDO later than
        // this after SYNC, so none arrives after the next SYNC to mix two cycles.
        SdoOp::write_u32(0x1007, 0, sync_window_us(cfg.timing.cycle_period_us)),
        // Quick stop: ramp at 0x6085, then switch on disabled by itself (option code 2),
        // so the stop sequence can wait for the ramp instead of trusting defaults.
        SdoOp::write_u16(0x605A, 0, QUICK_STOP_OPTION_RAMP as u16),
        SdoOp::write_u32(0x6085, 0, cfg.drive.quick_stop_deceleration),
        SdoOp::write_u16(0x6007, 0, cfg.drive.connection_loss.code() as u16),
        SdoOp::write_u32(
            0x1016,
            1,
            (u32::from(cfg.gateway().get()) << 16) | u32::from(t.gateway_heartbeat_timeout_ms),
        ),
        // RPDO1: controlword + target torque (I16) or target velocity (I32).
        SdoOp::write_u32(0x1400, 1, 0x8000_0000 | (0x200 + n)),
        SdoOp::write_u8(0x1600, 0, 0),
        SdoOp::write_u32(0x1600, 1, 0x6040_0010),
        SdoOp::write_u32(0x1600, 2, if velocity { 0x60FF_0020 } else { 0x6071_0010 }),
        SdoOp::write_u8(0x1600, 0, 2),
        SdoOp::write_u8(0x1400, 2, rpdo_type),
        SdoOp::write_u16(0x1400, 5, t.rpdo_timeout_ms),
        SdoOp::write_u32(0x1400, 1, 0x200 + n),
        // TPDO1: statusword + torque actual, every SYNC.
        SdoOp::write_u32(0x1800, 1, 0x8000_0000 | (0x180 + n)),
        SdoOp::write_u8(0x1A00, 0, 0),
        SdoOp::write_u32(0x1A00, 1, 0x6041_0010),
        SdoOp::write_u32(0x1A00, 2, 0x6077_0010),
        SdoOp::write_u8(0x1A00, 0, 2),
        SdoOp::write_u8(0x1800, 2, sync_type),
        SdoOp::write_u32(0x1800, 1, 0x180 + n),
        // TPDO2: position + velocity actual, every SYNC.
        SdoOp::write_u32(0x1801, 1, 0x8000_0000 | (0x280 + n)),
        SdoOp::write_u8(0x1A01, 0, 0),
        SdoOp::write_u32(0x1A01, 1, 0x6064_0020),
        SdoOp::write_u32(0x1A01, 2, 0x606C_0020),
        SdoOp::write_u8(0x1A01, 0, 2),
        SdoOp::write_u8(0x1801, 2, sync_type),
        SdoOp::write_u32(0x1801, 1, 0x280 + n),
        // Unused PDOs off (bit 31): RPDO2..4 and TPDO3..4, such as a factory TPDO3 that
        // sends by its event timer.
        SdoOp::write_u32(0x1401, 1, 0x8000_0000 | (0x300 + n)),
        SdoOp::write_u32(0x1402, 1, 0x8000_0000 | (0x400 + n)),
        SdoOp::write_u32(0x1403, 1, 0x8000_0000 | (0x500 + n)),
        SdoOp::write_u32(0x1802, 1, 0x8000_0000 | (0x380 + n)),
        SdoOp::write_u32(0x1803, 1, 0x8000_0000 | (0x480 + n)),
        // Heartbeat last: monitoring starts when the drive has confirmed it.
        SdoOp::write_u16(0x1017, 0, t.drive_heartbeat_ms),
    ]);
    s
}
