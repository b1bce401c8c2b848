// The right half of the hall's shell, blocker-only: instances (`instance_of`) take part in no
// simulation, so each mirrored piece has this stand-in, placed like it (scale x by -1). It is
// the talk's "export the other half as an outdoor blocker": the left half's outdoor simulation
// (PRT material 6), and the floor's (0) and the statue's (2, 4). Its colour is what the
// floor's bounces gather from it.
/*PRT
PrtBlocker6
PrtBlocker0 DiffuseCoef(cPlaster)
PrtBlocker2
PrtBlocker4
*/

float3 cPlaster <string UIWidget = "Color";> = {0.75, 0.7, 0.62};

float4 main(float4 prt : COLOR0) : COLOR { return 0; }
