// Columns: exported with no blocker (the talk's "column exported with no blocker": the floor
// does not shadow them, PRT material 1), and blockers of the floor's simulation (material 0),
// where their stone colour tints the light they bounce onto the floor. Spectral(1): one column
// has a bluish stone (a scene-file override of cStone), which mono transfer would lose.
/*PRT
PrtReceiver1 SHOrder(4) Rays(512) Spectral(1) DiffuseCoef(cStone)
PrtBlocker0 DiffuseCoef(cStone)
*/

float3 cStone <string UIWidget = "Color";> = {0.82, 0.8, 0.76};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
