type Frame = Record<string, unknown> | null | undefined;

interface Vehicle {
  x: number;
  y: number;
  vx?: number;
  vy?: number;
  heading?: number;
  speed?: number;
  length?: number;
  width?: number;
  is_ego?: boolean;
  crashed?: boolean;
}

/** Top-down view of the road around the ego vehicle, drawn from recorded kinematics (metres). */
export function HighwayView({ frame }: { frame: Frame }) {
  const f = frame ?? {};
  const vehicles = (Array.isArray(f.vehicles) ? f.vehicles : []) as Vehicle[];
  const ego = vehicles.find((v) => v.is_ego) ?? vehicles[0];
  const lanes = typeof f.lanes_count === "number" ? f.lanes_count : 4;
  const laneW = typeof f.lane_width === "number" ? f.lane_width : 4;
  const ex = ego?.x ?? (typeof f.ego_x === "number" ? f.ego_x : 0);
  const behind = 20;
  const ahead = 65;
  const top = -laneW / 2;
  const height = lanes * laneW;
  const scale = 8; // px per metre
  const W = (behind + ahead) * scale;
  const H = height * scale;
  const X = (x: number) => (x - ex + behind) * scale;
  const Y = (y: number) => (y - top) * scale;
  const speed = typeof f.ego_speed === "number" ? f.ego_speed : ego?.speed;
  // lane dashes scroll with the ego so that motion is visible
  const dashOffset = -((ex * scale) % 40);
  return (
    <div className="highway-wrap">
      <svg className="highway-view" viewBox={`0 -6 ${W} ${H + 12}`} role="img" data-testid="highway-view"
        aria-label={`Highway with ${vehicles.length} vehicles; ego speed ${speed?.toFixed?.(1) ?? "?"} m/s`}>
        <rect x={0} y={0} width={W} height={H} className="hw-road" />
        {Array.from({ length: lanes - 1 }, (_, i) => (
          <line key={i} x1={0} x2={W} y1={(i + 1) * laneW * scale} y2={(i + 1) * laneW * scale}
            className="hw-lane" strokeDasharray="20 20" strokeDashoffset={dashOffset} />
        ))}
        <line x1={0} x2={W} y1={0} y2={0} className="hw-edge" />
        <line x1={0} x2={W} y1={H} y2={H} className="hw-edge" />
        {vehicles.map((v, i) => {
          const len = (v.length ?? 5) * scale;
          const wid = (v.width ?? 2) * scale;
          const deg = ((v.heading ?? 0) * 180) / Math.PI;
          const cls = "hw-car" + (v.is_ego ? " ego" : "") + (v.crashed ? " crashed" : "");
          return (
            <g key={i} transform={`translate(${X(v.x)}, ${Y(v.y)}) rotate(${deg})`} className={cls}>
              <rect x={-len / 2} y={-wid / 2} width={len} height={wid} rx={4} />
              <rect x={len / 2 - 10} y={-wid / 2 + 3} width={6} height={wid - 6} rx={2} className="hw-windshield" />
            </g>
          );
        })}
      </svg>
      <div className="hw-legend">
        <span className="dot ego" /> ego {typeof speed === "number" ? `· ${speed.toFixed(1)} m/s` : ""}
        {f.crashed ? <span className="badge danger">crashed</span> : null}
      </div>
    </div>
  );
}
